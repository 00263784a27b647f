"""Sub-commands of ``paretochair``; each module exposes ``register(subparsers)``."""

from __future__ import annotations

import argparse
from collections.abc import Callable

from . import can, caregiver, demo, evolve, policies, replay_ticks, report, run, sim, version

Register = Callable[["argparse._SubParsersAction[argparse.ArgumentParser]"], None]

#: Registration functions, in the order ``paretochair --help`` lists them.
COMMANDS: tuple[Register, ...] = (
    version.register,
    demo.register,
    run.register,
    replay_ticks.register,
    policies.register,
    evolve.register,
    sim.register,
    can.register,
    caregiver.register,
    report.register,
)
