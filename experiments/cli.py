"""The ``t42`` command: the single entry point to everything a user runs.

Subcommands live in :mod:`experiments.commands`, one module per area; each module defines
``register(subparsers, plot_subparsers)`` and sets ``func`` on its parsers via
``set_defaults(func=...)``. ``t42 plot NAME`` collects the figures.

Exit status: 0 done; 2 bad input (one line on stderr naming the argument, no traceback — for
a usage error, a ``ValueError`` or an ``OSError`` such as an unwritable path); 130 interrupted
(Ctrl-C, one line); a command may define others (``t42 hil``: 1 after a hardware fault).
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence
from typing import NoReturn

import experiments.commands as _commands
from experiments.inputs import CREATED_DIRS, error_text, remove_empty_created_dirs

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


class Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line on stderr (``t42 CMD -h`` has the
    full usage), exit status 2; subcommand parsers inherit it."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see `{self.prog} -h`)\n")


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every discovered subcommand."""
    parser = Parser(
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
    # Each command's parser reports the arguments it does not know (see main).
    for choices in (sub.choices, plot_sub.choices):
        for command_parser in choices.values():
            command_parser.set_defaults(_parser=command_parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen subcommand; returns the process exit code."""
    parser = build_parser()
    try:
        args, extra = parser.parse_known_args(argv)
        if extra:
            getattr(args, "_parser", parser).error(f"unrecognized arguments: {' '.join(extra)}")
    except SystemExit as exc:  # a usage error (already printed) or -h
        return exc.code if isinstance(exc.code, int) else EXIT_BAD_INPUT
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return EXIT_BAD_INPUT
    name = " ".join(["t42", *(w for w in (args.command, getattr(args, "figure", None)) if w)])
    try:
        code = int(func(args) or 0)
    except KeyboardInterrupt:
        print(f"\n{name}: interrupted", file=sys.stderr)
        code = EXIT_INTERRUPTED
    except (ValueError, OSError) as exc:  # bad input or an unusable path: one clear line
        print(f"{name}: error: {error_text(exc)}", file=sys.stderr)
        code = EXIT_BAD_INPUT
    if code != 0:
        remove_empty_created_dirs()  # a failed command leaves no empty output directory
    CREATED_DIRS.clear()
    return code



if __name__ == "__main__":
    sys.exit(main())
