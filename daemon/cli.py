"""The ``paretochair`` command line: one parser, sub-commands registered per concern.

Every sub-command module in :mod:`paretochair.daemon.commands` exposes
``register(subparsers)``, which adds its parser and sets ``handler`` to a function
``(args) -> exit code``. Only the module of the command being run is imported; the others
are listed by name and help. Errors of any paretochair layer become one clear line on
stderr and exit code 1; argument errors exit with 2 (argparse's convention).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Collection, Sequence

from .commands import COMMANDS, register, register_listed
from .errors import ERRORS

Handler = Callable[[argparse.Namespace], int]


def build_parser(full: Collection[str] | None = None) -> argparse.ArgumentParser:
    """The parser: the commands in ``full`` with their whole parsers (None: every one),
    the others by name and help only."""
    parser = argparse.ArgumentParser(
        prog="paretochair",
        description="Smart-wheelchair controller carrying a Pareto set of policies.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        if full is None or name in full:
            register(name)(sub)
        else:
            register_listed(sub, name)
    return parser


def command_of(argv: Sequence[str]) -> str | None:
    """The sub-command ``argv`` names (its first word that is not an option), if any."""
    first = next((a for a in argv if not a.startswith("-")), None)
    return first if first in COMMANDS else None


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``), run the sub-command, return its code."""
    words = sys.argv[1:] if argv is None else argv
    command = command_of(words)
    parser = build_parser(() if command is None else (command,))
    args = parser.parse_args(words)
    handler: Handler = args.handler
    try:
        return handler(args)
    except ERRORS as err:
        print(f"paretochair {args.command}: error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
