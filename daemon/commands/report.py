"""``paretochair report``: regenerate the paper's experiments as ``DIR/results.md``."""

from __future__ import annotations

import argparse
from pathlib import Path

from . import help_of


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``report`` sub-command."""
    p = sub.add_parser(
        "report",
        help=help_of("report"),
        description=(
            "Reproduce the paper's experiments (anthrax fronts and seven policies, both "
            "shuttle-run fronts, speed distributions, switching through the daemon, "
            "transfer, NSGA2-LS against NSGA-II) from the project's code and recorded "
            "seeds into DIR/results.md with PNG figures and DIR/results.json. --full "
            "(the default) runs the stated budgets (about 2 h on 2 cores); --quick runs "
            "small ones for CI, whose numbers are not the report's."
        ),
    )
    p.add_argument("-o", "--out", required=True, metavar="DIR", help="output directory")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true", help="small budgets (CI, a few minutes)")
    mode.add_argument("--full", action="store_true", help="the report's budgets (default)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    """Build the report; print where it went."""
    # Imported when run: the report composes the demo command (a cycle at import time).
    from ..report.budget import FULL, QUICK  # noqa: PLC0415
    from ..report.build import QUICK_BANNER, build_report  # noqa: PLC0415

    budgets = QUICK if args.quick else FULL
    built = build_report(Path(args.out), budgets, progress=not args.no_progress)
    if args.quick:
        print(QUICK_BANNER)
    print(f"wrote {built.results} ({len(built.figures)} figures) in {built.seconds:.0f} s")
    print(f"wrote {built.record}")
    return 0
