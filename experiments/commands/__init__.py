"""``t42`` subcommands: one module per area, each with ``register(subparsers, plot_subparsers)``.

:mod:`experiments.cli` imports every module in this package, so adding a command never means
editing a shared list.
"""
