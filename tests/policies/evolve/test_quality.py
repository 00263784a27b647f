"""Search quality: NSGA2-LS against pymoo's NSGA-II, and against exact FSC fronts.

Budgets are small so that the suite stays quick; the numbers at larger budgets are in
``bench/bench_evolve.py``.
"""

from __future__ import annotations

import numpy as np
import pytest

from paretochair.daemon.problems import default_registry
from paretochair.policies.evolve.archive import hypervolume
from paretochair.policies.evolve.config import RunConfig
from paretochair.policies.evolve.executors import InlineExecutor
from paretochair.policies.evolve.registry import ProblemOptions
from paretochair.policies.evolve.runner import evolve, operators_from_config, worker_context
from paretochair.policies.fsc_deterministic import enumerate_front

BUDGET = 3000
SEEDS = range(5)


def _evolve(name: str, seed: int, evaluations: int, **settings):
    problem, reference = default_registry().build(
        name, ProblemOptions(**settings.pop("options", {}))
    )
    config = RunConfig(problem=name, seed=seed, evaluations=evaluations, workers=0, **settings)
    operators = operators_from_config(problem, config)
    with InlineExecutor(worker_context(problem, operators)) as executor:
        result = evolve(problem, config, executor, reference_point=reference, operators=operators)
    return problem, reference, result


@pytest.mark.slow
@pytest.mark.parametrize("name", ["zdt1", "dtlz2"])
def test_median_hypervolume_is_within_2_percent_of_pymoo_nsga2(name):
    from pymoo.algorithms.moo.nsga2 import NSGA2  # noqa: PLC0415 - reference only
    from pymoo.optimize import minimize  # noqa: PLC0415
    from pymoo.problems import get_problem  # noqa: PLC0415

    ours, theirs = [], []
    for seed in SEEDS:
        _, reference, result = _evolve(name, seed, BUDGET, local_search="off")
        assert result.evaluations == BUDGET
        ours.append(result.hypervolume)
        pymoo = minimize(get_problem(name), NSGA2(pop_size=100), ("n_eval", BUDGET), seed=seed)
        theirs.append(hypervolume(np.asarray(pymoo.F), reference))
    assert np.median(ours) >= 0.98 * np.median(theirs)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["tiger", "anthrax"])
def test_evolved_fsc_front_matches_the_enumerated_deterministic_front(name):
    nodes = 2
    for seed in (0, 1):
        problem, reference, result = _evolve(
            name, seed, BUDGET, nodes=nodes, options={"nodes": nodes}
        )
        exact = enumerate_front(problem.model, nodes)
        signs = np.array([o.sign for o in problem.objectives])
        enumerated = hypervolume(exact.values * signs, reference)
        assert enumerated > 0
        assert result.hypervolume >= 0.99 * enumerated
