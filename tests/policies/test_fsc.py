"""Stochastic FSCs: softmax, sampling, exact value, analytic gradient, Monte-Carlo runs."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.stats import norm

from paretochair.policies.errors import PolicyConfigError
from paretochair.policies.fsc import (
    FSCEvaluator,
    FSCPolicy,
    batch_probabilities,
    probabilities,
    simulate,
    softmax,
    spec_for,
)
from paretochair.policies.fsc_spec import FSCSpec
from paretochair.policies.mrpomdp import MRPOMDP, load_model

TIGER = load_model("tiger")
ANTHRAX = load_model("anthrax")


def _random_genome(spec: FSCSpec, rng: np.random.Generator, scale: float = 3.0) -> np.ndarray:
    return rng.uniform(-scale, scale, spec.n_params)


# ----------------------------------------------------------------------------- softmax


@settings(max_examples=60, deadline=None)
@given(hnp.arrays(np.float64, (3, 5), elements=st.floats(-1e4, 1e4)))
def test_softmax_is_a_distribution_for_any_logits(x: np.ndarray):
    p = softmax(x)
    assert np.all(np.isfinite(p))
    assert np.all(p >= 0)
    np.testing.assert_allclose(p.sum(axis=-1), 1.0, rtol=0, atol=2e-15)  # (2K + 2) ulps
    np.testing.assert_allclose(softmax(x + 1234.5), p, rtol=1e-9, atol=1e-300)


def test_softmax_matches_the_textbook_formula_and_survives_huge_logits():
    x = np.array([0.3, -1.2, 2.0])
    np.testing.assert_allclose(softmax(x), np.exp(x) / np.exp(x).sum(), rtol=1e-15)
    p = softmax(np.array([1000.0, 999.0, -1000.0]))
    np.testing.assert_allclose(p[:2], [1 / (1 + math.e**-1), 1 / (1 + math.e)], rtol=1e-14)
    assert p[2] == 0.0


def test_genome_layout_is_psi_then_eta_row_major():
    spec = spec_for(ANTHRAX, 2)
    assert spec.n_params == 2 * 4 + 2 * 2 * 2
    genome = np.full(spec.n_params, -30.0)
    genome[1 * 4 + 2] = 30.0  # node 1 -> action 2 (study)
    for n, z, m in ((0, 0, 1), (0, 1, 0), (1, 0, 0), (1, 1, 1)):
        genome[8 + (n * 2 + z) * 2 + m] = 30.0
    psi, eta = probabilities(spec, genome)
    assert psi.shape == (2, 4)
    assert eta.shape == (2, 2, 2)
    assert psi[1].round(12).tolist() == [0, 0, 1, 0]
    assert np.argmax(eta, axis=-1).tolist() == [[1, 0], [0, 1]]
    psi_b, eta_b = batch_probabilities(spec, np.stack([genome, genome]))
    np.testing.assert_array_equal(psi_b[1], psi)
    np.testing.assert_array_equal(eta_b[0], eta)


def test_spec_must_match_the_model():
    spec = FSCSpec(2, ("a", "b"), ("x", "y"))
    with pytest.raises(PolicyConfigError, match="does not match model 'tiger'"):
        FSCEvaluator(TIGER, spec)
    with pytest.raises(PolicyConfigError, match="has 14 parameters, got shape"):
        FSCEvaluator(TIGER, spec_for(TIGER, 2)).values(np.zeros(5))
    with pytest.raises(PolicyConfigError, match="NaN or infinite"):
        FSCEvaluator(TIGER, spec_for(TIGER, 1)).values([np.nan] * 5)


# ----------------------------------------------------------------------------- sampling


def test_act_and_step_draw_from_psi_and_eta():
    spec = spec_for(ANTHRAX, 3)
    rng = np.random.default_rng(7)
    policy = FSCPolicy(spec, _random_genome(spec, rng, 1.5))
    assert policy.start_node == 0
    draws = 20_000
    for node in range(3):
        actions = np.bincount([policy.act(node, rng) for _ in range(draws)], minlength=4)
        _assert_frequencies(actions, policy.psi[node], draws)
    nodes = np.bincount([policy.step(2, 1, rng) for _ in range(draws)], minlength=3)
    _assert_frequencies(nodes, policy.eta[2, 1], draws)
    with pytest.raises(PolicyConfigError, match="node 3 is out of range"):
        policy.act(3, rng)
    with pytest.raises(PolicyConfigError, match="observation must be an integer index"):
        policy.step(0, "suspicious", rng)  # type: ignore[arg-type]


def _assert_frequencies(counts: np.ndarray, p: np.ndarray, n: int) -> None:
    # 4.5 binomial standard errors per cell: with < 10 cells per call, a false failure
    # has probability < 1e-4.
    se = np.sqrt(n * p * (1 - p))
    assert np.all(np.abs(counts - n * p) <= 4.5 * se + 1e-9), (counts, n * p)


# ----------------------------------------------------------------------------- exact value


def _reference_values(model: MRPOMDP, psi: np.ndarray, eta: np.ndarray) -> np.ndarray:
    """Policy evaluation written from the definition with loops, by value iteration."""
    n_nodes, n_s = psi.shape[0], model.n_states
    t = np.zeros((n_nodes, n_s, n_nodes, n_s))
    r = np.zeros((n_nodes, n_s, model.n_objectives))
    for n in range(n_nodes):
        for s in range(n_s):
            for a in range(model.n_actions):
                for s2 in range(n_s):
                    p = psi[n, a] * model.transitions[a, s, s2]
                    r[n, s] += p * model.rewards[:, a, s, s2]
                    for z in range(model.n_observations):
                        for m in range(n_nodes):
                            t[n, s, m, s2] += p * model.observation_probs[a, s2, z] * eta[n, z, m]
    v = np.zeros_like(r)
    sweeps = int(math.log(1e-15) / math.log(model.discount)) + 1
    for _ in range(sweeps):
        v = r + model.discount * np.einsum("nsmt,mtk->nsk", t, v)
    return model.start @ v[0]


@pytest.mark.parametrize("model", [TIGER, ANTHRAX], ids=["tiger", "anthrax"])
@pytest.mark.parametrize("n_nodes", [1, 2, 3])
def test_exact_value_matches_a_loop_by_loop_reference(model: MRPOMDP, n_nodes: int):
    spec = spec_for(model, n_nodes)
    genome = _random_genome(spec, np.random.default_rng(n_nodes))
    evaluator = FSCEvaluator(model, spec)
    expected = _reference_values(model, *probabilities(spec, genome))
    np.testing.assert_allclose(evaluator.values(genome), expected, rtol=1e-10)


def test_closed_form_values_of_one_node_controllers():
    # tiger, always listen: harm 1 per step forever, never any treasure.
    spec = spec_for(TIGER, 1)
    listen = np.array([30.0, -30, -30, 0, 0])
    np.testing.assert_allclose(
        FSCEvaluator(TIGER, spec).values(listen), [0.0, 20.0], rtol=1e-12, atol=1e-12
    )
    # anthrax, wait only: V(normal) = 3000 p g^4 / (1 - (1 - p) g - p g^6), p = 0.01.
    spec = spec_for(ANTHRAX, 1)
    g, p = ANTHRAX.discount, 0.01
    deaths = 3000 * p * g**4 / (1 - (1 - p) * g - p * g**6)
    wait = np.array([-30.0, -30, -30, 30, 0, 0])
    np.testing.assert_allclose(
        FSCEvaluator(ANTHRAX, spec).values(wait), [deaths, 0, 0], rtol=1e-12, atol=1e-12
    )


def test_batches_give_bit_identical_values_to_single_rows():
    spec = spec_for(ANTHRAX, 3)
    evaluator = FSCEvaluator(ANTHRAX, spec)
    genomes = np.random.default_rng(3).uniform(-4, 4, (17, spec.n_params))
    batch = evaluator.batch_genome_values(genomes)
    evaluator.chunk = 4  # chunking bounds memory and changes nothing
    np.testing.assert_array_equal(evaluator.batch_genome_values(genomes), batch)
    order = np.random.default_rng(4).permutation(17)
    np.testing.assert_array_equal(evaluator.batch_genome_values(genomes[order]), batch[order])
    for i in (0, 5, 16):
        np.testing.assert_array_equal(
            evaluator.batch_genome_values(genomes[i : i + 1])[0], batch[i]
        )
        np.testing.assert_array_equal(evaluator.batch_genome_values(genomes[: i + 1])[i], batch[i])
        np.testing.assert_allclose(evaluator.values(genomes[i]), batch[i], rtol=1e-12)
    v = evaluator.value_function(genomes[0])
    assert v.shape == (3, 6, 3)
    np.testing.assert_allclose(ANTHRAX.start @ v[0], batch[0], rtol=1e-12)


# ----------------------------------------------------------------------------- Monte Carlo

# Each case: model, nodes, seed, repetitions. The horizon H is chosen per case so that the
# discounted tail left out, gamma^H max|R_k| / (1 - gamma), is below 1e-6 |V_k| for every
# objective: 1e-4 of the standard error the test demands (<= 1 % of |V_k|), so the
# truncation bias is negligible. That takes H ~ 290 days for tiger (gamma^H ~ 4e-7) and
# H ~ 2400 for anthrax (gamma^H ~ 4e-11).
MC_CASES = [
    (TIGER, 2, 11, 4000),
    (TIGER, 3, 12, 4000),
    (ANTHRAX, 2, 21, 16000),
    (ANTHRAX, 3, 22, 12000),
]
MC_COMPARISONS = sum(model.n_objectives for model, *_ in MC_CASES)
# Bonferroni: the family of comparisons fails by chance no more often than one 4-SE test.
MC_Z = float(norm.isf(2 * norm.sf(4.0) / (2 * MC_COMPARISONS)))


def _horizon(model: MRPOMDP, values: np.ndarray, tolerance: float = 1e-6) -> int:
    gamma = model.discount
    r_max = np.max(np.abs(model.rewards).reshape(model.n_objectives, -1), axis=1)
    tails = tolerance * np.abs(values) * (1 - gamma) / r_max
    return int(np.ceil(np.max(np.log(tails) / math.log(gamma))))


@pytest.mark.parametrize(
    ("model", "n_nodes", "seed", "repetitions"),
    MC_CASES,
    ids=[f"{m.name}-{n}" for m, n, *_ in MC_CASES],
)
def test_exact_value_agrees_with_monte_carlo(
    model: MRPOMDP, n_nodes: int, seed: int, repetitions: int
):
    spec = spec_for(model, n_nodes)
    rng = np.random.default_rng(seed)
    genome = _random_genome(spec, rng, 2.0)
    exact = FSCEvaluator(model, spec).values(genome)
    horizon = _horizon(model, exact)
    r_max = np.abs(model.rewards).reshape(model.n_objectives, -1).max(axis=1)
    tail = model.discount**horizon * r_max / (1 - model.discount)
    assert np.all(tail <= 1e-6 * np.abs(exact))
    totals = simulate(model, spec, genome, horizon, repetitions, rng, discounted=True)
    mean = totals.mean(axis=0)
    se = totals.std(axis=0, ddof=1) / math.sqrt(repetitions)
    assert np.all(se <= 0.01 * np.abs(exact)), se / np.abs(exact)  # enough samples
    assert np.all(tail <= 1e-2 * se)  # the truncated tail is negligible
    assert np.all(np.abs(mean - exact) <= MC_Z * se), (mean - exact) / se


def test_undiscounted_simulation_matches_the_exact_expected_totals():
    # Paper Fig. 4: 5000 days x 50 repetitions, here for a stochastic 3-node controller.
    spec = spec_for(ANTHRAX, 3)
    rng = np.random.default_rng(5)
    genome = _random_genome(spec, rng, 2.0)
    totals = simulate(ANTHRAX, spec, genome, 5000, 50, rng)
    assert totals.shape == (50, 3)
    expected = FSCEvaluator(ANTHRAX, spec).expected_totals(genome, 5000)
    se = totals.std(axis=0, ddof=1) / math.sqrt(50)
    z = norm.isf(2 * norm.sf(4.0) / (2 * 3))
    assert np.all(np.abs(totals.mean(axis=0) - expected) <= z * se)
    discounted = FSCEvaluator(ANTHRAX, spec).expected_totals(genome, 4000, discounted=True)
    np.testing.assert_allclose(discounted, FSCEvaluator(ANTHRAX, spec).values(genome), rtol=1e-12)


def test_simulation_is_reproducible_and_checks_its_arguments():
    spec = spec_for(TIGER, 2)
    genome = _random_genome(spec, np.random.default_rng(0))
    a = simulate(TIGER, spec, genome, 50, 7, np.random.default_rng(1))
    b = simulate(TIGER, spec, genome, 50, 7, np.random.default_rng(1))
    np.testing.assert_array_equal(a, b)
    with pytest.raises(PolicyConfigError, match="steps must be an integer >= 1"):
        simulate(TIGER, spec, genome, 0, 7, np.random.default_rng(1))
    with pytest.raises(PolicyConfigError, match="repetitions must be an integer >= 1"):
        simulate(TIGER, spec, genome, 5, 2.5, np.random.default_rng(1))  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- gradient

GRADIENT_CASES = [
    (TIGER, 0.95),
    (TIGER, 0.99),
    (ANTHRAX, 0.99),
    (ANTHRAX, 0.9),
]


def _finite_difference(
    evaluator: FSCEvaluator, genome: np.ndarray, w: np.ndarray, h: float = 1e-4
) -> np.ndarray:
    out = np.empty_like(genome)
    for i in range(genome.size):
        e = np.zeros_like(genome)
        e[i] = h
        out[i] = (w @ evaluator.values(genome + e) - w @ evaluator.values(genome - e)) / (2 * h)
    return out


@pytest.mark.parametrize(
    ("model", "gamma"), GRADIENT_CASES, ids=[f"{m.name}-{g}" for m, g in GRADIENT_CASES]
)
@pytest.mark.parametrize("n_nodes", [1, 2, 3, 5])
def test_gradient_matches_central_differences(model: MRPOMDP, gamma: float, n_nodes: int):
    model = dataclasses.replace(model, discount=gamma)
    spec = spec_for(model, n_nodes)
    evaluator = FSCEvaluator(model, spec)
    rng = np.random.default_rng(100 + n_nodes)
    for scale in (1.0, 4.0):
        genome = _random_genome(spec, rng, scale)
        w = rng.normal(size=model.n_objectives)
        values, grad = evaluator.value_and_gradient(genome, w)
        np.testing.assert_allclose(values, evaluator.values(genome), rtol=1e-13)
        fd = _finite_difference(evaluator, genome, w)
        assert np.linalg.norm(grad - fd) <= 1e-5 * np.linalg.norm(fd)


@pytest.mark.parametrize("model", [TIGER, ANTHRAX], ids=["tiger", "anthrax"])
@pytest.mark.parametrize("n_nodes", [1, 4])
def test_every_softmax_row_of_the_gradient_sums_to_zero(model: MRPOMDP, n_nodes: int):
    # Scale 10 puts logits anywhere in the genome bounds: nearly deterministic rows, where
    # a naive softmax backward pass loses the zero sum to rounding at the value's scale.
    spec = spec_for(dataclasses.replace(model, discount=0.99), n_nodes)
    evaluator = FSCEvaluator(dataclasses.replace(model, discount=0.99), spec)
    rng = np.random.default_rng(9)
    n, a, z = spec.n_nodes, spec.n_actions, spec.n_observations
    for scale in (1.0, 5.0, 10.0):
        for _ in range(3):
            genome = _random_genome(spec, rng, scale)
            _, grad = evaluator.value_and_gradient(genome, rng.normal(size=model.n_objectives))
            sums = np.concatenate(
                [
                    grad[: n * a].reshape(n, a).sum(axis=1),
                    grad[n * a :].reshape(n * z, n).sum(axis=1),
                ]
            )
            assert sums.size == n + n * z  # one sum per softmax row
            assert np.all(np.abs(sums) <= 1e-12 * np.linalg.norm(grad))


def test_gradient_checks_its_weights():
    evaluator = FSCEvaluator(TIGER, spec_for(TIGER, 1))
    with pytest.raises(PolicyConfigError, match="weights must be a finite vector of length 2"):
        evaluator.value_and_gradient(np.zeros(5), [1.0, 2.0, 3.0])
