"""FSCProblem: the MR-POMDP as the evolution engine sees it."""

from __future__ import annotations

import hashlib
from importlib import resources

import numpy as np
import pytest

from paretochair.policies.errors import EvolutionError
from paretochair.policies.evolve.fsc_problem import FSCProblem
from paretochair.policies.evolve.problem import DifferentiableProblem, Evaluation, Problem
from paretochair.policies.fsc import FSCEvaluator
from paretochair.policies.fsc_spec import FSCSpec
from paretochair.policies.mrpomdp import load_model

ANTHRAX = load_model("anthrax")


def test_implements_both_protocols_with_the_models_objectives():
    problem = FSCProblem(ANTHRAX, 3)
    assert isinstance(problem, Problem)
    assert isinstance(problem, DifferentiableProblem)
    assert problem.name == "anthrax"
    assert problem.objectives == ANTHRAX.objectives
    assert problem.constraints == ()
    n = 3 * 4 + 9 * 2
    np.testing.assert_array_equal(problem.lower, np.full(n, -10.0))
    np.testing.assert_array_equal(problem.upper, np.full(n, 10.0))
    assert FSCProblem(ANTHRAX, 2, logit_bound=5.0).upper.tolist() == [5.0] * (8 + 8)


def test_evaluate_is_exact_ignores_seeds_and_does_not_depend_on_the_batch():
    problem = FSCProblem(ANTHRAX, 3)
    rng = np.random.default_rng(0)
    genomes = rng.uniform(problem.lower, problem.upper, (9, problem.lower.size))
    seeds = rng.integers(0, 2**63, 9, dtype=np.uint64)
    result = problem.evaluate(genomes, seeds)
    assert isinstance(result, Evaluation)
    assert result.values.shape == (9, 3)
    assert result.violations.shape == (9, 0)
    assert result.cost == 9
    other_seeds = problem.evaluate(genomes, seeds[::-1].copy())
    np.testing.assert_array_equal(other_seeds.values, result.values)
    alone = problem.evaluate(genomes[4:5], seeds[:1])
    np.testing.assert_array_equal(alone.values[0], result.values[4])
    evaluator = FSCEvaluator(ANTHRAX, problem.spec)
    np.testing.assert_allclose(result.values[2], evaluator.values(genomes[2]), rtol=1e-12)
    empty = problem.evaluate(np.zeros((0, genomes.shape[1])), np.zeros(0, dtype=np.uint64))
    assert empty.values.shape == (0, 3)
    assert empty.cost == 0


def test_value_and_gradient_in_natural_senses():
    tiger = load_model("tiger")  # treasure is maximised, harm minimised
    problem = FSCProblem(tiger, 2)
    genome = np.random.default_rng(1).uniform(-3, 3, problem.lower.size)
    weights = np.array([1.0, -0.5])
    values, grad = problem.value_and_gradient(genome, weights)
    np.testing.assert_allclose(
        values, problem.evaluate(genome[None], np.zeros(1, np.uint64)).values[0], rtol=1e-12
    )
    h = 1e-5
    step = np.zeros_like(genome)
    step[3] = h
    up = weights @ problem.value_and_gradient(genome + step, weights)[0]
    down = weights @ problem.value_and_gradient(genome - step, weights)[0]
    assert grad[3] == pytest.approx((up - down) / (2 * h), rel=1e-6)


def test_describe_records_spec_model_hash_and_size():
    problem = FSCProblem(ANTHRAX, 2)
    description = problem.describe()
    assert isinstance(description.spec, FSCSpec)
    assert description.spec == problem.spec
    assert description.spec.actions == ANTHRAX.actions
    assert description.control_period is None
    assert description.limits is None
    data = resources.files("paretochair.policies").joinpath("models/anthrax.yaml").read_bytes()
    assert description.source_sha256 == hashlib.sha256(data).hexdigest()
    assert description.details["model"] == "anthrax"
    assert (description.details["states"], description.details["actions"]) == (6, 4)
    assert description.details["n_nodes"] == 2


def test_bad_input_is_refused_with_evolution_errors():
    problem = FSCProblem(ANTHRAX, 2)
    with pytest.raises(EvolutionError, match=r"genomes must have shape \(B, 16\)"):
        problem.evaluate(np.zeros((2, 15)), np.zeros(2, np.uint64))
    with pytest.raises(EvolutionError, match="one seed per genome"):
        problem.evaluate(np.zeros((2, 16)), np.zeros(3, np.uint64))
    bad = np.zeros((1, 16))
    bad[0, 3] = np.nan
    with pytest.raises(EvolutionError, match="NaN or infinite"):
        problem.evaluate(bad, np.zeros(1, np.uint64))
    with pytest.raises(EvolutionError, match="weights must be a finite vector of length 3"):
        problem.value_and_gradient(np.zeros(16), np.ones(2))
