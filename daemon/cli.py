"""The ``paretochair`` command line: one parser, sub-commands registered per concern.

Every sub-command module in :mod:`paretochair.daemon.commands` exposes
``register(subparsers)``, which adds its parser and sets ``handler`` to a function
``(args) -> exit code``. Errors of any paretochair layer become one clear line on
stderr and exit code 1; argument errors exit with 2 (argparse's convention).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from .commands import COMMANDS
from .errors import ERRORS

Handler = Callable[[argparse.Namespace], int]


def build_parser() -> argparse.ArgumentParser:
    """The full parser with every registered sub-command."""
    parser = argparse.ArgumentParser(
        prog="paretochair",
        description="Smart-wheelchair controller carrying a Pareto set of policies.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for register in COMMANDS:
        register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``), run the sub-command, return its code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Handler = args.handler
    try:
        return handler(args)
    except ERRORS as err:
        print(f"paretochair {args.command}: error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
