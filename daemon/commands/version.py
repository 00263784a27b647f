"""``paretochair version``: the installed version and its key dependencies."""

from __future__ import annotations

import argparse
from importlib import metadata

from . import help_of


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``version`` sub-command."""
    parser = sub.add_parser("version", help=help_of("version"))
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    """Print ``paretochair X`` and the versions of the libraries it drives."""
    print(f"paretochair {metadata.version('paretochair')}")
    for dist in ("numpy", "python-can", "cantools", "eclipse-zenoh", "pymunk", "numba", "moocore"):
        try:
            print(f"  {dist} {metadata.version(dist)}")
        except metadata.PackageNotFoundError:
            print(f"  {dist} (not installed)")
    return 0
