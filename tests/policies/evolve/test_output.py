"""The final set: re-evaluation over seeds, provenance, export."""

from __future__ import annotations

import numpy as np

from paretochair.daemon.problems import default_registry
from paretochair.policies.evolve.config import RunConfig
from paretochair.policies.evolve.executors import InlineExecutor
from paretochair.policies.evolve.output import build_pareto_set, code_version, reevaluate
from paretochair.policies.evolve.registry import ProblemOptions
from paretochair.policies.evolve.runner import evolve, operators_from_config, worker_context
from paretochair.policies.evolve.worker import WorkerContext

from .toys import NoisyConstrained


def test_reevaluation_measures_mean_and_spread_over_seeds():
    problem = NoisyConstrained(sigma=0.1)
    genomes = np.full((3, problem.n_var), 0.5)
    genomes[2, 0] = 0.1  # infeasible
    with InlineExecutor(WorkerContext(problem, {})) as ex:
        mean, spread, violations = reevaluate(
            problem, genomes, ex, seeds=200, seed=1, deterministic=False
        )
        once = reevaluate(problem, genomes, ex, seeds=200, seed=1, deterministic=True)
    clean = NoisyConstrained(sigma=0.0).evaluate(genomes, np.zeros(3, dtype=np.uint64)).values
    np.testing.assert_allclose(mean, clean, atol=0.03)  # 200 seeds: standard error 0.007
    assert np.all(spread[:, 1] > 0.05)
    assert np.all(spread[:, 1] < 0.15)  # sigma = 0.1
    np.testing.assert_array_equal(spread[:, 0], 0.0)  # f1 has no noise
    np.testing.assert_allclose(violations[:, 0], [0.0, 0.0, 0.1])
    np.testing.assert_array_equal(once[1], 0.0)
    assert sum(problem.calls[-1:]) <= 64  # batched


def test_fsc_set_has_exact_values_and_full_provenance():
    registry = default_registry()
    problem, reference = registry.build("anthrax", ProblemOptions(nodes=1))
    config = RunConfig(problem="anthrax", seed=2, evaluations=600, nodes=1, workers=0)
    ops = operators_from_config(problem, config)
    with InlineExecutor(worker_context(problem, ops)) as ex:
        result = evolve(problem, config, ex, reference_point=reference, operators=ops)
        pset = build_pareto_set(problem, result, config, ex, deterministic=True)
    exact = problem.evaluate(pset.params, np.zeros(len(pset), dtype=np.uint64)).values
    np.testing.assert_array_equal(pset.values, exact)
    np.testing.assert_array_equal(pset.spread, 0.0)
    assert pset.provenance.config["run"] == config.to_dict()
    assert pset.provenance.config["problem"]["n_nodes"] == 1
    assert pset.provenance.evaluations == result.evaluations
    assert code_version() == pset.provenance.code_version
