"""The ``t42`` command: the single entry point to everything a user runs.

Subcommands live in :mod:`experiments.commands`, one module per area; each module defines
``register(subparsers, plot_subparsers)`` and sets ``func`` on its parsers via
``set_defaults(func=...)``. ``t42 plot NAME`` collects the figures.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence

import experiments.commands as _commands


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every discovered subcommand."""
    parser = argparse.ArgumentParser(
        prog="t42",
        description="Energy-gradient-graph caging manipulation on the Yale OpenHand Model T42.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    plot = sub.add_parser("plot", help="draw a figure (see `t42 plot -h`)")
    plot_sub = plot.add_subparsers(dest="figure", metavar="FIGURE")
    plot.set_defaults(func=lambda args: plot.print_help() or 2)
    for info in sorted(pkgutil.iter_modules(_commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{_commands.__name__}.{info.name}")
        module.register(sub, plot_sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen subcommand; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    try:
        return int(func(args) or 0)
    except ValueError as exc:  # bad user input: one clear line, no traceback
        print(f"t42 {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
