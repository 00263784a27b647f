"""The ``paretochair`` console script and ``python -m paretochair.daemon``."""

from __future__ import annotations

import subprocess
import sys

import pytest

from paretochair.daemon.cli import build_parser, command_of, main
from paretochair.daemon.commands import COMMANDS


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


def test_the_command_list_is_the_same_whether_or_not_the_commands_are_imported():
    # only the command being run is imported; `paretochair --help` lists the others by
    # the same name and help their own parsers give
    assert build_parser(()).format_help() == build_parser().format_help()
    for name in COMMANDS:
        assert name in build_parser(()).format_help()


def test_a_command_is_found_after_options_and_an_unknown_one_is_refused(capsys):
    assert command_of(["run", "--config", "x"]) == "run"
    assert command_of(["--flag", "version"]) == "version"
    assert command_of(["nonsense"]) is None
    with pytest.raises(SystemExit) as exc:
        main(["nonsense"])
    assert exc.value.code == 2
    assert "invalid choice: 'nonsense'" in capsys.readouterr().err
