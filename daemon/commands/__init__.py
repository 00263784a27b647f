"""Sub-commands of ``paretochair``: one module each, imported only when its command runs.

Each module exposes ``register(subparsers)``, which adds its parser (with its one-line
help from :data:`COMMANDS`) and sets ``handler``. The table names the modules, so that
the parser lists every command without importing any: a command loads what it needs and
no more — ``paretochair run`` on the chair (or in the VM tier's emulated machine, where
every module costs seconds) not scipy, the evolution engine or matplotlib. This is
python-can's lazy name → module registry, for commands.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

Register = Callable[["argparse._SubParsersAction[argparse.ArgumentParser]"], None]


@dataclass(frozen=True)
class Command:
    """One sub-command."""

    module: str
    """Its module in this package."""
    help: str
    """Its line in ``paretochair --help``."""


#: Every sub-command, in the order ``paretochair --help`` lists them.
COMMANDS: dict[str, Command] = {
    "version": Command("version", "print the installed versions"),
    "demo": Command(
        "demo", "the daemon drives the simulated chair over CAN while the preference changes"
    ),
    "run": Command("run", "run the controller daemon (on the chair, or with --sim)"),
    "replay-ticks": Command("replay_ticks", "re-run a tick recording and check every decision"),
    "policies": Command("policies", "inspect, select from, plot and merge Pareto sets"),
    "evolve": Command("evolve", "evolve a Pareto set of policies with NSGA2-LS"),
    "sim": Command("sim", "the simulator: drive a simulated chair, draw courses"),
    "can": Command("can", "record, replay and decode CAN sessions"),
    "caregiver": Command(
        "caregiver", "set the preference, lower the mode, read the status of a chair over Zenoh"
    ),
    "report": Command("report", "reproduce the paper's experiments: DIR/results.md with figures"),
}


def help_of(name: str) -> str:
    """The one-line help of command ``name`` (for its module's parser)."""
    return COMMANDS[name].help


def register(name: str) -> Register:
    """The ``register`` function of command ``name`` (imports its module)."""
    module = importlib.import_module(f"{__name__}.{COMMANDS[name].module}")
    return cast(Register, module.register)


def register_listed(sub: argparse._SubParsersAction[argparse.ArgumentParser], name: str) -> None:
    """Add command ``name`` by its name and help only (it is not the one being run)."""
    sub.add_parser(name, help=help_of(name))
