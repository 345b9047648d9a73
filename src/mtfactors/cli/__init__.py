"""The ``mtfactors`` command line.

Each sub-command lives in its own module of this package and provides
``add_parser(subparsers)``, which registers the sub-command with a ``run(args)``
function as its default. User errors (``ValueError``, ``TypeError``,
``OSError``) become one line on stderr and exit code 2; a failed job of
``reproduce`` (a worker died, or a bug) one line and exit code 1. Every
command checks all its options and input files before any expensive work.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import NoReturn

from ..experiments.backends import JobError
from . import collect, evaluate, fit, learn, plot_curves, render, reproduce, types

COMMANDS = (collect, render, fit, types, reproduce, evaluate, learn, plot_curves)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit code 2 (argparse's own code)
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="mtfactors",
        description="Multi-task learning of factored-state transition models (MT-factors, Simm, Hachiya and "
        "Sugiyama 2012) and model-based RL on the lake crossing task. A typical session: collect data, fit a "
        "model, look at its types, evaluate a policy with it; or reproduce the paper's experiment in one "
        "command (`mtfactors reproduce --preset quick --out runs/quick`; presets quick, paper, beyond, tiny).",
        epilog="`mtfactors COMMAND --help` gives the options of a command, each with its default.",
    )
    from .. import __version__

    parser.add_argument("--version", action="version", version=f"mtfactors {__version__}")
    subparsers = parser.add_subparsers(dest="command", title="commands", metavar="COMMAND", parser_class=_Parser)
    for command in COMMANDS:
        command.add_parser(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:  # a bare `mtfactors`: the usage with every command and what it does
        parser.print_help(sys.stderr)
        return 2
    try:
        return args.run(args) or 0
    except (ValueError, TypeError, OSError, ImportError) as error:  # ImportError: an optional extra missing
        message = str(error).splitlines()[0] if str(error) else type(error).__name__
        print(f"mtfactors {args.command}: error: {message}", file=sys.stderr)
        return 2
    except JobError as error:  # a job of reproduce failed: not the user's input, but one line too
        print(f"mtfactors {args.command}: error: {str(error).splitlines()[0]}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"mtfactors {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
