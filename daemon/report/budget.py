"""The report's budgets: ``--full`` (the report's numbers) and ``--quick`` (CI's check).

Issue #15 item 8. The full budgets are what a 2-core machine runs in about two hours;
the quick ones only show that every experiment runs, draws its figure and yields finite
numbers — **their numbers are not the report's**.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

#: Measured on the 2-core development machine (Intel Xeon, 2 workers where a run has
#: them), for the estimate --full states before it starts: anthrax FSC evaluations per
#: second (conjugate-gradient local search and the final ε-archive included: one
#: 50,000-evaluation run takes 9-15 s, 4 and 2 nodes), shuttle-run trial steps per second
#: on the fast kernel during evolution (paper formulation: the shipped set's 250,000
#: evaluations of 20,000 steps in 1114 s; deployable: 250,000 in 2128 s), pymunk chair
#: steps per second, and the daemon + simulated chair's speed factor over real time.
ANTHRAX_EVALS_PER_S = 3500.0
KERNEL_STEPS_PER_S = {"shuttle-run": 4.5e6, "shuttle-run-deployable": 2.35e6}
PYMUNK_STEPS_PER_S = 3500.0
SWITCHING_SPEED_FACTOR = 18.0


@dataclass(frozen=True)
class Budgets:
    """Every size the report's experiments take."""

    mode: Literal["quick", "full"]
    """Which set of budgets."""
    anthrax_nodes: tuple[int, ...]
    """FSC sizes of the anthrax fronts (paper Fig. 3: up to 4 nodes)."""
    anthrax_seeds: int
    """Independent NSGA2-LS runs per FSC size (and NSGA-II runs at the comparison size)."""
    anthrax_evaluations: int
    """Evaluations per anthrax run."""
    anthrax_compare_nodes: int
    """The FSC size at which NSGA2-LS meets NSGA-II."""
    fig4_days: int
    """Days per Monte-Carlo repetition of the seven policies (paper: 5000)."""
    fig4_repetitions: int
    """Repetitions per policy (paper: 50)."""
    shuttle_seeds: int
    """Seeds per shuttle-run formulation and algorithm."""
    shuttle_evaluations: int
    """Evaluation units per shuttle-run run (a trial is one unit)."""
    shuttle_steps: int | None
    """Trial length of the shuttle-run runs (None: the formulation's, 20,000)."""
    population: int
    """Population size of every optimisation run (both algorithms)."""
    speed_trials: int
    """pymunk trials per policy for the speed distributions (paper: six)."""
    speed_steps: int
    """Steps per speed trial (three minutes at 20 Hz = 3600)."""
    switching_minutes: float
    """Simulated minutes per phase of the switching run (paper: 40 minutes in all)."""
    transfer_trials: int
    """Noisy trials per policy and course in the transfer test (issue: 10)."""
    transfer_steps: int
    """Steps per transfer trial."""
    workers: int
    """Worker processes of the shuttle-run's NSGA2-LS runs (results do not depend on it;
    anthrax runs inline, where a pool's overhead outweighs an evaluation's cost)."""
    seed_shuttle_runs: bool = False
    """Seed both algorithms' initial shuttle-run populations with the shipped set's
    policies (quick only: at its tiny budget random RNNs rarely reach a goal, and the
    attainment figures need feasible fronts)."""

    def estimate_seconds(self) -> dict[str, float]:
        """Expected wall time per part, from the rates measured on this machine."""
        steps = self.shuttle_steps or 20_000
        anthrax_evals = self.anthrax_seeds * self.anthrax_evaluations
        parts = {
            "anthrax fronts (NSGA2-LS)": len(self.anthrax_nodes)
            * anthrax_evals
            / ANTHRAX_EVALS_PER_S,
            "anthrax NSGA-II": anthrax_evals / (2 * ANTHRAX_EVALS_PER_S),
            "anthrax Fig. 4 simulation": 7 * self.fig4_days * self.fig4_repetitions / 2.5e5,
        }
        for name, rate in KERNEL_STEPS_PER_S.items():
            parts[f"{name} NSGA2-LS + NSGA-II"] = (
                2 * self.shuttle_seeds * self.shuttle_evaluations * steps / rate
            )
        parts["speed distributions (pymunk)"] = (
            3 * self.speed_trials * self.speed_steps / PYMUNK_STEPS_PER_S
        )
        parts["switching through the daemon"] = (
            3 * self.switching_minutes * 60 / SWITCHING_SPEED_FACTOR
        )
        parts["transfer (pymunk)"] = (
            2 * 3 * self.transfer_trials * self.transfer_steps / (PYMUNK_STEPS_PER_S)
        )
        return parts


FULL = Budgets(
    mode="full",
    anthrax_nodes=(2, 3, 4),
    anthrax_seeds=15,
    anthrax_evaluations=50_000,
    anthrax_compare_nodes=2,
    fig4_days=5000,
    fig4_repetitions=50,
    shuttle_seeds=5,
    shuttle_evaluations=25_000,
    shuttle_steps=None,
    population=100,
    speed_trials=6,
    speed_steps=3600,
    switching_minutes=40 / 3,
    transfer_trials=10,
    transfer_steps=3600,
    workers=2,
)

QUICK = Budgets(
    mode="quick",
    anthrax_nodes=(2, 3, 4),
    anthrax_seeds=3,
    anthrax_evaluations=1_200,
    anthrax_compare_nodes=2,
    fig4_days=1000,
    fig4_repetitions=10,
    shuttle_seeds=2,
    shuttle_evaluations=600,
    shuttle_steps=1000,
    population=20,
    speed_trials=6,
    speed_steps=1200,
    switching_minutes=0.5,
    transfer_trials=3,
    transfer_steps=1200,
    workers=0,
    seed_shuttle_runs=True,
)
