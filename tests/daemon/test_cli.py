"""The ``paretochair`` console script and ``python -m paretochair.daemon``."""

from __future__ import annotations

import subprocess
import sys

from paretochair.daemon.cli import main


def test_version_subcommand(capsys):
    assert main(["version"]) == 0
    assert capsys.readouterr().out.startswith("paretochair ")


def test_module_entry_point_runs_as_installed_package():
    out = subprocess.run(
        [sys.executable, "-m", "paretochair.daemon", "version"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "numpy" in out.stdout
