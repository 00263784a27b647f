"""Optimisation runs for the report: NSGA2-LS (ours) and NSGA-II (pymoo) on one footing.

Both see the same problem object, the same SBX and polynomial-mutation parameters
(:class:`~paretochair.policies.evolve.config.RunConfig`'s), the same population size,
evaluation budget and hypervolume reference point. NSGA-II's front is the archive of
*everything it evaluated* — an :class:`ArchiveCallback` collects every offspring pymoo
evaluated, generation by generation — not its final population, so that both
algorithms are measured on what they found.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import moocore
import numpy as np
import numpy.typing as npt
from pymoo.algorithms.moo.nsga2 import NSGA2
from pymoo.core.callback import Callback
from pymoo.core.problem import Problem as PymooProblem
from pymoo.operators.crossover.sbx import SBX
from pymoo.operators.mutation.pm import PM
from pymoo.optimize import minimize

from ...policies.arrays import FloatArray
from ...policies.evolve.config import RunConfig
from ...policies.evolve.executors import make_executor
from ...policies.evolve.problem import Problem
from ...policies.evolve.runner import evolve, operators_from_config, worker_context
from ...policies.objectives import signs
from .stats import hypervolume, nondominated

#: Hypervolume-over-evaluations samples per NSGA-II run (from its archive).
CURVE_POINTS = 40


@dataclass(frozen=True, eq=False)
class RunOutcome:
    """One seed's run of one algorithm."""

    algorithm: str
    """``NSGA2-LS`` or ``NSGA-II``."""
    seed: int
    """The run's seed."""
    front: FloatArray
    """(K, M) the feasible non-dominated values found, minimisation form."""
    genomes: FloatArray
    """(K, n) their genomes (NSGA2-LS only; NSGA-II: empty)."""
    hypervolume: float
    """moocore's hypervolume of ``front`` against the problem's reference point."""
    curve: FloatArray
    """(R, 2) evaluations, hypervolume over the run."""
    shares: FloatArray
    """(R, 1 + operators) evaluations, then each operator's budget share (NSGA2-LS)."""
    operators: tuple[str, ...]
    """Operator names of ``shares``."""
    evaluations: int
    """Evaluation units spent (dropped children included)."""
    seconds: float
    """Wall time of the run."""


def run_nsga2ls(
    problem: Problem,
    config: RunConfig,
    reference: FloatArray,
    workers: int,
    initial: FloatArray | None = None,
) -> RunOutcome:
    """One NSGA2-LS run with ``config`` (its seed, budget and operators); ``initial``:
    genomes that seed the initial population (the rest is uniform)."""
    t0 = time.monotonic()
    operators = operators_from_config(problem, config)
    with make_executor(worker_context(problem, operators), workers=workers) as executor:
        result = evolve(
            problem,
            config,
            executor,
            reference_point=reference,
            operators=operators,
            initial_genomes=initial,
        )
    values = result.archive_values if result.archive_values is not None else result.values
    violations = (
        result.archive_violations if result.archive_violations is not None else result.violations
    )
    genomes = result.archive_genomes if result.archive_genomes is not None else result.genomes
    f = np.asarray(values, dtype=np.float64) * signs(problem.objectives)
    ok = np.asarray(violations).reshape(len(f), -1).sum(axis=1) <= 0
    front_f, front_x = f[ok], np.asarray(genomes)[ok]
    keep = _nondominated_rows(front_f)
    rows = result.history.as_array()
    columns = result.history.columns
    ev = rows[:, columns.index("evaluations")]
    curve = np.column_stack([ev, rows[:, columns.index("hypervolume")]])
    share_cols = [i for i, c in enumerate(columns) if c.startswith("share:")]
    return RunOutcome(
        algorithm="NSGA2-LS",
        seed=int(config.seed or 0),
        front=front_f[keep],
        genomes=front_x[keep],
        hypervolume=hypervolume(front_f[keep], reference),
        curve=curve,
        shares=np.column_stack([ev, rows[:, share_cols]]),
        operators=tuple(columns[i].removeprefix("share:") for i in share_cols),
        evaluations=result.evaluations_made,
        seconds=time.monotonic() - t0,
    )


def _nondominated_rows(f: FloatArray) -> npt.NDArray[np.intp]:
    """Indices of the non-dominated rows of ``f`` (the first of equal rows)."""
    if len(f) == 0:
        return np.zeros(0, dtype=np.intp)
    _, first = np.unique(f, axis=0, return_index=True)
    first = np.sort(first)
    keep: npt.NDArray[np.intp] = first[moocore.is_nondominated(f[first])]
    return keep


class AsPymooProblem(PymooProblem):  # type: ignore[misc, unused-ignore]
    """One of our problems as a pymoo problem (the same code, the same numbers), in
    minimisation form; each evaluated row gets its own seed from a generator seeded
    with ``seed``."""

    def __init__(self, problem: Problem, seed: int) -> None:
        self.inner = problem
        self._signs = signs(problem.objectives)
        self._rng = np.random.default_rng(seed)
        super().__init__(
            n_var=problem.lower.shape[0],
            n_obj=len(problem.objectives),
            n_ieq_constr=len(problem.constraints),
            xl=problem.lower,
            xu=problem.upper,
        )

    def _evaluate(self, x: FloatArray, out: dict[str, Any], *args: Any, **kwargs: Any) -> None:
        seeds = self._rng.integers(0, 2**63, len(x), dtype=np.uint64)
        done = self.inner.evaluate(np.asarray(x, dtype=np.float64), seeds)
        out["F"] = done.values * self._signs
        if self.n_ieq_constr:
            out["G"] = done.violations


class ArchiveCallback(Callback):  # type: ignore[misc, unused-ignore]
    """Keeps every solution pymoo evaluated: the initial population and each offspring."""

    def __init__(self) -> None:
        super().__init__()
        self.f: list[FloatArray] = []
        self.cv: list[FloatArray] = []
        self.evaluations: list[int] = []

    def notify(self, algorithm: Any) -> None:
        """After each generation: store the solutions it evaluated."""
        batch = algorithm.pop if algorithm.n_iter == 1 else algorithm.off
        if batch is None or len(batch) == 0:
            return
        self.f.append(np.asarray(batch.get("F"), dtype=np.float64))
        cv = batch.get("CV")
        self.cv.append(np.zeros(len(batch)) if cv is None else np.asarray(cv, float).reshape(-1))
        self.evaluations.append(int(algorithm.evaluator.n_eval))


def run_nsga2(
    problem: Problem,
    config: RunConfig,
    reference: FloatArray,
    evaluations_per_row: int = 1,
    initial: FloatArray | None = None,
) -> RunOutcome:
    """One pymoo NSGA-II run at the same budget, population and SBX/PM parameters.

    ``evaluations_per_row``: evaluation units one pymoo evaluation costs (a genome of a
    problem on K fixed scenarios costs K), so that both algorithms spend the same units.
    ``initial``: genomes that seed the initial population, the rest drawn uniformly from
    a generator seeded with the run's seed.
    """
    t0 = time.monotonic()
    n = problem.lower.shape[0]
    sampling: Any = None
    if initial is not None:
        rng = np.random.default_rng(int(config.seed or 0))
        given = np.clip(np.asarray(initial, dtype=np.float64), problem.lower, problem.upper)
        given = given[: config.population]
        rest = rng.uniform(problem.lower, problem.upper, (config.population - len(given), n))
        sampling = np.vstack([given, rest])
    prob_var = config.pm_prob_var if config.pm_prob_var is not None else 1.0 / n
    algorithm = NSGA2(
        pop_size=config.population,
        crossover=SBX(
            prob=config.sbx_prob,
            eta=config.sbx_eta,
            prob_var=config.sbx_prob_var,
            prob_exch=config.sbx_prob_exchange,
        ),
        mutation=PM(eta=config.pm_eta, prob_var=prob_var),
        **({} if sampling is None else {"sampling": sampling}),
    )
    archive = ArchiveCallback()
    budget = max(config.population, int(config.evaluations or 0) // evaluations_per_row)
    minimize(
        AsPymooProblem(problem, int(config.seed or 0)),
        algorithm,
        ("n_eval", budget),
        seed=int(config.seed or 0),
        callback=archive,
        verbose=False,
    )
    f_all = np.vstack(archive.f)
    cv_all = np.concatenate(archive.cv)
    ends = np.cumsum([len(f) for f in archive.f])
    marks = np.unique(np.linspace(0, len(ends) - 1, min(CURVE_POINTS, len(ends))).astype(int))
    curve = np.array(
        [
            (
                archive.evaluations[i] * evaluations_per_row,
                _hv_of(f_all[: ends[i]], cv_all[: ends[i]], reference),
            )
            for i in marks
        ]
    )
    front = _front_of(f_all, cv_all)
    return RunOutcome(
        algorithm="NSGA-II",
        seed=int(config.seed or 0),
        front=front,
        genomes=np.zeros((0, n)),
        hypervolume=hypervolume(front, reference),
        curve=curve,
        shares=np.zeros((0, 1)),
        operators=(),
        evaluations=int(archive.evaluations[-1]) * evaluations_per_row,
        seconds=time.monotonic() - t0,
    )


def _front_of(f: FloatArray, cv: FloatArray) -> FloatArray:
    ok = cv <= 0
    return nondominated(f[ok]) if ok.any() else np.zeros((0, f.shape[1]))


def _hv_of(f: FloatArray, cv: FloatArray, reference: FloatArray) -> float:
    return hypervolume(_front_of(f, cv), reference)
