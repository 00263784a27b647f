"""The report committed in ``docs/report/`` (issue #15): a whole ``--full`` run, shown by
the README.

``paretochair report -o docs/report --full`` writes it; these tests keep what is
committed whole — its record, every figure its text shows, the README's view of it.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from paretochair.daemon.report.record import ReportRecord

ROOT = Path(__file__).resolve().parents[1]
REPORT = ROOT / "docs" / "report"
#: Every experiment of a full report (the headings of its record).
EXPERIMENTS = {
    "anthrax fronts",
    "anthrax seven policies",
    "anthrax NSGA2-LS vs NSGA-II",
    "shuttle-run fronts",
    "shuttle-run speed distributions",
    "transfer",
    "shuttle-run NSGA2-LS vs NSGA-II",
    "switching through the daemon",
}
#: What the README must show of it (issue #15: at least the two fronts and the switching).
README_FIGURES = ("anthrax_front.png", "shuttle_fronts.png", "switching.png")

IMAGE = re.compile(r"!\[[^\]]*\]\(([^)]+)\)")


def test_the_committed_report_is_a_full_run_with_every_experiment_recorded():
    record = ReportRecord.model_validate_json((REPORT / "results.json").read_text("utf-8"))
    assert record.mode == "full"
    assert {e.name for e in record.experiments} == EXPERIMENTS
    assert all(e.wall_seconds > 0 for e in record.experiments)
    text = (REPORT / "results.md").read_text("utf-8")
    assert "QUICK" not in text
    assert "NOT VALID" not in text  # the switching run had no time-out and no miss


def test_every_figure_the_report_shows_is_committed():
    shown = IMAGE.findall((REPORT / "results.md").read_text("utf-8"))
    assert len(shown) >= 8
    for name in shown:
        path = REPORT / name
        assert path.is_file(), name
        assert path.stat().st_size > 1000, name


@pytest.mark.parametrize("figure", README_FIGURES)
def test_the_readme_shows_the_fronts_and_the_switching_run(figure):
    readme = (ROOT / "README.md").read_text("utf-8")
    assert f"docs/report/{figure}" in IMAGE.findall(readme)
    assert (REPORT / figure).is_file()
