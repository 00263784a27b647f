"""What an evaluator runs for a batch of offspring: plain evaluations and local searches.

:func:`execute` is a pure function of the problem, the local searches and the batch, so
it gives the same outcomes in this process, in a process-pool worker or on a Dask
worker. Plain children are evaluated in one ``Problem.evaluate`` call; the children of
each local search are handed to it together (the greedy search runs them in lock-step).
How a window is cut into batches therefore changes only the batch sizes the problem
sees, never an outcome (the problem protocol requires results independent of the batch).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import EvolutionError
from .operators import LocalSearch, evaluate_rows
from .problem import Problem
from .records import Offspring, Outcome

#: Environment variables that pin BLAS/OpenMP to one thread in every worker, so that K
#: workers use K cores and a result never depends on a library's thread count.
SINGLE_THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
}


@dataclass(frozen=True)
class WorkerContext:
    """What every worker holds for a whole run: the problem and the local searches."""

    problem: Problem
    """The problem to evaluate (must pickle, to reach process and Dask workers)."""
    searches: Mapping[int, LocalSearch]
    """The portfolio's local searches, by operator index."""


def execute(context: WorkerContext, batch: Sequence[Offspring]) -> list[Outcome]:
    """Outcomes of ``batch``, in order."""
    outcomes: list[Outcome | None] = [None] * len(batch)
    plain = [i for i, o in enumerate(batch) if o.operator not in context.searches]
    if plain:
        genomes = np.stack([batch[i].genome for i in plain])
        seeds = np.array([batch[i].seed for i in plain], dtype=np.uint64)
        values, violations, row_cost = evaluate_rows(context.problem, genomes, seeds)
        for row, i in enumerate(plain):
            outcomes[i] = Outcome(
                genome=batch[i].genome,
                values=values[row],
                violations=violations[row],
                cost=row_cost,
            )
    for index, search in context.searches.items():
        chosen = [i for i, o in enumerate(batch) if o.operator == index]
        if not chosen:
            continue
        results = search.search(context.problem, [batch[i] for i in chosen])
        if len(results) != len(chosen):
            raise EvolutionError(f"local search {search.name!r} returned the wrong count")
        for i, result in zip(chosen, results, strict=True):
            outcomes[i] = result
    done: list[Outcome] = []
    for outcome in outcomes:
        if outcome is None:  # every index is covered by one of the two branches above
            raise EvolutionError("internal error: an offspring was not executed")
        done.append(outcome)
    return done


# Per-process state of pool workers: the context, set once by the initializer.
_CONTEXT: WorkerContext | None = None


def init_process(context: WorkerContext) -> None:
    """Process-pool initializer: pin BLAS threads and keep the context."""
    global _CONTEXT  # noqa: PLW0603 - one context per worker process, set once
    os.environ.update(SINGLE_THREAD_ENV)
    limit_blas_threads()
    _CONTEXT = context


def execute_in_process(batch: Sequence[Offspring]) -> list[Outcome]:
    """Process-pool task: :func:`execute` with the worker's context."""
    if _CONTEXT is None:
        raise EvolutionError("worker process was not initialised with a context")
    return execute(_CONTEXT, batch)


def limit_blas_threads() -> None:
    """Limit already-loaded BLAS libraries to one thread, when threadpoolctl is installed.

    The environment variables only act on libraries loaded after they are set; a spawned
    worker gets them from its parent's environment before it imports numpy (see
    :class:`~paretochair.policies.evolve.executors.ProcessExecutor`), so this is a
    second line of defence, not a requirement.
    """
    try:
        import threadpoolctl  # type: ignore[import-not-found,unused-ignore]  # noqa: PLC0415
    except ImportError:
        return
    threadpoolctl.threadpool_limits(1)
