"""The final set: re-evaluation over seeds, provenance, export."""

from __future__ import annotations

import numpy as np

from paretochair.daemon.problems import default_registry
from paretochair.policies.evolve.config import RunConfig
from paretochair.policies.evolve.executors import InlineExecutor
from paretochair.policies.evolve.output import (
    CROSSCHECK_TRIALS,
    build_pareto_set,
    code_version,
    noise_epsilon,
    reevaluate,
    trial_stats,
)
from paretochair.policies.evolve.registry import ProblemOptions
from paretochair.policies.evolve.runner import evolve, operators_from_config, worker_context
from paretochair.policies.evolve.session import SessionPaths, run_session
from paretochair.policies.evolve.worker import WorkerContext
from paretochair.policies.paretoset import QUANTILE_LEVELS
from paretochair.policies.setfile import read_set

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


def test_trial_stats_count_violations_and_order_quantiles():
    values = np.array([[[1.0, 5.0], [3.0, 5.0], [2.0, 5.0], [10.0, 5.0]]])  # 1 policy, 4 trials
    violations = np.array([[[0.0], [0.2], [0.0], [0.1]]])
    stats = trial_stats(values, violations)
    assert stats.trials == 4
    np.testing.assert_array_equal(stats.violated, [[2]])
    np.testing.assert_allclose(stats.violations, [[0.075]])
    np.testing.assert_allclose(stats.quantiles[0, 0], np.quantile([1, 3, 2, 10], QUANTILE_LEVELS))
    np.testing.assert_array_equal(stats.quantiles[0, 1], 5.0)
    np.testing.assert_array_equal(stats.spread[0, 1], 0.0)


def test_a_deployable_set_is_built_out_of_sample_and_checked_as_deployed(tmp_path):
    """A tiny run of shuttle-run-deployable through the session, as `evolve` runs it."""
    registry = default_registry()
    config = RunConfig(
        problem="shuttle-run-deployable",
        seed=3,
        evaluations=160,
        steps=150,
        population=8,
        workers=0,
        reevaluations=6,
        max_policies=3,
        local_search="off",
    )
    out = tmp_path / "set.json"
    session = run_session(config, registry, SessionPaths(output=out))
    pset = read_set(out)
    assert session.result.problem == "shuttle-run-deployable"
    assert pset.trials == 6
    assert pset.quantiles is not None
    assert pset.quantiles.shape == (len(pset), 2, 5)
    assert pset.violated is not None
    assert pset.violated.shape == (len(pset), 3)
    config_doc = pset.provenance.config
    assert config_doc["problem"]["scenarios"] == 4
    assert config_doc["out_of_sample"]["trials"] == 6
    cross = config_doc["crosscheck"]
    assert len(cross["seeds"]) == CROSSCHECK_TRIALS
    assert cross["raw"]["problem"]["backend"] == "pymunk"
    assert cross["as_deployed"]["problem"]["command_filter"] == "EnvelopeFilter"
    assert np.array(cross["as_deployed"]["values"]).shape == (len(pset), CROSSCHECK_TRIALS, 2)
    # 150 steps reach no goal: every policy violates no-goal in every trial
    np.testing.assert_array_equal(pset.violated[:, 0], 6)
    assert not pset.feasible.any()
    assert config_doc["epsilon"] is None or len(config_doc["epsilon"]) == 2


def test_a_noisy_final_set_keeps_no_two_policies_closer_than_two_standard_errors():
    rng = np.random.default_rng(5)
    # 40 policies on a line laps = 20..40, power per lap rising with it; noise sd 2 laps and
    # 300 per lap over 32 trials: standard errors 0.35 and 53
    n, trials = 40, 32
    laps = np.linspace(20.0, 40.0, n)
    ppl = 4700.0 + 60.0 * (laps - 20.0)
    noise = rng.normal(size=(n, trials, 2)) * np.array([2.0, 300.0])
    values = np.stack([laps, ppl], axis=1)[:, None, :] + noise
    stats = trial_stats(values, np.zeros((n, trials, 1)))
    rows = np.arange(n)
    eps = noise_epsilon(stats, rows)
    assert eps is not None
    np.testing.assert_allclose(eps, 2.0 * np.median(stats.spread, axis=0) / np.sqrt(trials))
    assert 0.5 < eps[0] < 0.9
    assert 75.0 < eps[1] < 130.0
    # nothing varies: no noise, no ε (the problem's own resolution applies)
    flat = trial_stats(np.ones((3, 4, 2)), np.zeros((3, 4, 1)))
    assert noise_epsilon(flat, np.arange(3)) is None
    assert noise_epsilon(stats, np.zeros(0, dtype=np.int64)) is None
