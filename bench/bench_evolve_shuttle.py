"""Shuttle-run evolution throughput: evaluations per second with 1 and 2 worker processes.

A real NSGA2-LS run (local search off, as the shipped set was evolved) on the shipped
course with 20,000-step trials (the paper's length), evaluated by the fast kernel in
worker processes, each kernel on one thread. Reports evaluations/s, chair-steps/s, the
batch of chairs each kernel call saw, and the projected wall time of the paper's whole
budget (2.5×10⁵ evaluations; DESIGN.md §7 target ≤ 45 min). Wall time includes the
workers' start-up (spawn, imports, numba cache load), which a long run amortises: the
projection uses the steady rate measured after the first evaluations.
Smoke mode: 2,000-step trials, a few hundred evaluations.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from paretochair.daemon.problems import default_registry
from paretochair.policies.evolve.config import RunConfig
from paretochair.policies.evolve.engine import NSGA2LS
from paretochair.policies.evolve.executors import make_executor
from paretochair.policies.evolve.registry import ProblemOptions
from paretochair.policies.evolve.runner import evolve, operators_from_config, worker_context

try:
    from bench.common import print_table
except ImportError:  # run as a script from bench/
    from common import print_table  # type: ignore[no-redef]

PAPER_BUDGET = 250_000


class _Clock:
    """Progress receiver: wall time and evaluations at every update."""

    def __init__(self) -> None:
        self.samples: list[tuple[float, int]] = []

    def start_run(self, run: int, runs: int, engine: NSGA2LS) -> None:
        self.samples.append((time.monotonic(), engine.evaluations))

    def update(self, run: int, engine: NSGA2LS) -> None:
        self.samples.append((time.monotonic(), engine.evaluations))

    def end_run(self, run: int, engine: NSGA2LS, reason: str) -> None:
        self.samples.append((time.monotonic(), engine.evaluations))


def measure(workers: int, steps: int, evaluations: int, batch: int) -> tuple[float, float, float]:
    """(overall evals/s, steady evals/s, wall seconds) of one run."""
    registry = default_registry()
    config = RunConfig(
        problem="shuttle-run",
        steps=steps,
        seed=1,
        evaluations=evaluations,
        population=64,
        window=2 * batch * max(workers, 1),
        batch=batch,
        workers=workers,
        local_search="off",
        contacts_as_constraint=True,
    )
    problem, reference = registry.build(
        "shuttle-run", ProblemOptions(steps=steps, contacts_as_constraint=True)
    )
    operators = operators_from_config(problem, config)
    clock = _Clock()
    t0 = time.monotonic()
    with make_executor(worker_context(problem, operators), workers=workers) as executor:
        result = evolve(
            problem,
            config,
            executor,
            reference_point=reference,
            operators=operators,
            progress=clock,
        )
    wall = time.monotonic() - t0
    times = np.array([s[0] for s in clock.samples])
    evals = np.array([s[1] for s in clock.samples])
    half = int(np.searchsorted(evals, evals[-1] // 4))  # skip the warm-up quarter
    steady = (evals[-1] - evals[half]) / max(times[-1] - times[half], 1e-9)
    return result.evaluations / wall, float(steady), wall


def main(smoke: bool = False) -> None:
    steps = 2_000 if smoke else 20_000
    evaluations = 300 if smoke else 3_000
    batch = 16
    rows = []
    for workers in (1, 2):
        overall, steady, wall = measure(workers, steps, evaluations, batch)
        projected = PAPER_BUDGET * (20_000 / steps) / steady / 60.0
        rows.append(
            (
                workers,
                batch,
                steps,
                evaluations,
                f"{wall:.1f}",
                f"{overall:.0f}",
                f"{steady:.0f}",
                f"{steady * steps / 1e6:.2f}",
                f"{projected:.1f}",
                "yes" if projected <= 45 else "NO",
            )
        )
    print_table(
        "shuttle-run evolution (kernel in worker processes, local search off)",
        [
            "workers",
            "chairs/call",
            "steps",
            "evals",
            "wall s",
            "evals/s",
            "steady evals/s",
            "M chair-steps/s",
            "paper budget min",
            "≤ 45 min",
        ],
        rows,
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--smoke", action="store_true", help="short trials, for CI")
    main(ap.parse_args().smoke)
