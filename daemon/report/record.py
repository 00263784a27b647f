"""What every experiment of the report records, so that anyone can rerun it.

``results.json`` (beside ``results.md``) is a :class:`ReportRecord`: the machine, the
mode (quick or full), the code version and, per experiment, its evaluations, wall time
and seeds. It is written once at the end and validated like every file of the project.
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Literal

from pydantic import Field

from ...policies.schema import StrictModel


class Machine(StrictModel):
    """Where the report ran."""

    host: str
    """Host name."""
    cpu: str
    """CPU model (``/proc/cpuinfo``), or the platform's processor string."""
    cores: int
    """Cores the process may use."""
    python: str
    """Python version."""
    platform: str
    """Operating system and architecture."""


class ExperimentRecord(StrictModel):
    """One experiment of the report."""

    name: str
    """Short name, as its section in ``results.md`` is headed."""
    evaluations: int = Field(ge=0)
    """Evaluation units spent by optimisation runs (0: no optimisation, only simulation)."""
    simulated_steps: int = Field(default=0, ge=0)
    """Control steps simulated outside optimisation (re-evaluations, trials, the run)."""
    wall_seconds: float = Field(ge=0)
    """Wall time of the experiment on this machine, s."""
    seeds: tuple[int, ...] = ()
    """Every seed it used (runs, trials, bootstrap generators)."""
    settings: dict[str, str] = Field(default_factory=dict)
    """Its budget and parameters, as text (trial length, repetitions, node sizes, ...)."""


class ReportRecord(StrictModel):
    """``results.json``: the whole report's provenance."""

    format: Literal["paretochair.report"] = "paretochair.report"
    """File kind."""
    version: Literal[1] = 1
    """Format version."""
    mode: Literal["quick", "full"]
    """Which budgets ran (quick numbers are not the report's)."""
    code_version: str
    """The package's version and git commit."""
    machine: Machine
    """Where it ran."""
    wall_seconds: float = Field(ge=0)
    """Wall time of the whole report, s."""
    experiments: tuple[ExperimentRecord, ...]
    """One record per experiment, in report order."""


def this_machine() -> Machine:
    """The :class:`Machine` this process runs on."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return Machine(
        host=platform.node(),
        cpu=cpu,
        cores=len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1,
        python=platform.python_version(),
        platform=f"{platform.system()} {platform.release()} {platform.machine()}",
    )


@dataclass
class Meter:
    """Counts what an experiment spends while it runs (see :func:`metered`)."""

    name: str
    """The experiment's name."""
    evaluations: int = 0
    """Evaluation units so far."""
    simulated_steps: int = 0
    """Simulated control steps outside optimisation so far."""
    seeds: list[int] = field(default_factory=list)
    """Seeds used so far."""
    settings: dict[str, str] = field(default_factory=dict)
    """Budget and parameters."""
    started: float = field(default_factory=time.monotonic)
    """Monotonic start time."""

    def record(self) -> ExperimentRecord:
        """The experiment's record as of now."""
        return ExperimentRecord(
            name=self.name,
            evaluations=self.evaluations,
            simulated_steps=self.simulated_steps,
            wall_seconds=round(time.monotonic() - self.started, 2),
            seeds=tuple(dict.fromkeys(int(s) for s in self.seeds)),
            settings=dict(self.settings),
        )


@contextmanager
def metered(name: str, records: list[ExperimentRecord]) -> Iterator[Meter]:
    """A :class:`Meter` for one experiment; its record is appended to ``records`` at the end."""
    meter = Meter(name)
    yield meter
    records.append(meter.record())
