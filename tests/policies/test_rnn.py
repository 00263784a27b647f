"""RNN policies and the PolicyBank (paper §4.1, §4.4)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from paretochair.policies.bank import PolicyBank
from paretochair.policies.errors import PolicyConfigError
from paretochair.policies.rnn import RNNPolicy, RNNSpec, sigmoid


def test_paper_network_has_44_parameters():
    spec = RNNSpec()
    assert spec.n_params == 44
    assert spec.n_params == spec.n_hidden * (spec.n_hidden + spec.n_outputs + spec.n_inputs)
    assert spec.lower.shape == spec.upper.shape == (44,)


def test_step_matches_hand_computation():
    spec = RNNSpec(n_hidden=2)
    rng = np.random.default_rng(1)
    genome = rng.uniform(-3, 3, spec.n_params)
    w_hh = genome[:4].reshape(2, 2)
    w_hz = genome[4:14].reshape(2, 5)
    w_ah = genome[14:].reshape(2, 2)
    obs = np.array([4.0, 2.0, 1.0, 0.5, 8.0])  # 8 m is clipped to the 4 m range
    h = np.array([0.3, 0.7])
    z = np.clip(obs / 4.0, 0, 1)
    h_new = 1 / (1 + np.exp(-(w_hh @ h + w_hz @ z)))
    u = w_ah @ h_new
    expected = np.array([0.6, 2 * math.pi / 4]) / (1 + np.exp(-u)) + np.array([0.0, -math.pi / 4])
    action, h_out = RNNPolicy(spec, genome).step(obs, h)
    np.testing.assert_allclose(h_out, h_new, rtol=1e-14)
    np.testing.assert_allclose(action, expected, rtol=1e-14)


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 7))
def test_outputs_stay_inside_caps(seed, n_hidden):
    spec = RNNSpec(n_hidden=n_hidden)
    rng = np.random.default_rng(seed)
    policy = RNNPolicy(spec, rng.uniform(spec.lower, spec.upper))
    h = policy.reset()
    for _ in range(20):
        action, h = policy.step(rng.uniform(0, 5, 5), h)
        assert 0.0 <= action[0] <= 0.6
        assert -math.pi / 4 <= action[1] <= math.pi / 4
        assert np.all((h >= 0) & (h <= 1))


@pytest.mark.parametrize("n_policies", [1, 3, 50, 200])
def test_bank_is_bit_identical_to_stepping_each_policy_alone(n_policies):
    spec = RNNSpec()
    rng = np.random.default_rng(n_policies)
    genomes = rng.uniform(spec.lower, spec.upper, (n_policies, spec.n_params))
    bank = PolicyBank(spec, genomes)
    singles = [RNNPolicy(spec, g) for g in genomes]
    states = [p.reset() for p in singles]
    for _ in range(30):
        obs = rng.uniform(0, 4.5, 5)
        actions = bank.step(obs).copy()
        for i, policy in enumerate(singles):
            a, states[i] = policy.step(obs, states[i])
            assert np.array_equal(a, actions[i])
            assert np.array_equal(states[i], bank.hidden[i])


def test_bank_refuses_bad_observation_and_keeps_state():
    spec = RNNSpec()
    bank = PolicyBank(spec, np.zeros((2, spec.n_params)))
    bank.step(np.ones(5))
    before = bank.hidden.copy()
    with pytest.raises(PolicyConfigError, match="NaN"):
        bank.step([1.0, np.nan, 1.0, 1.0, 1.0])
    with pytest.raises(PolicyConfigError, match="5 entries"):
        bank.step(np.ones(4))
    assert np.array_equal(before, bank.hidden)


def test_wrong_genome_length_is_named():
    with pytest.raises(PolicyConfigError, match="44 parameters"):
        RNNPolicy(RNNSpec(), np.zeros(43))
    with pytest.raises(PolicyConfigError, match="NaN"):
        RNNPolicy(RNNSpec(), np.full(44, np.nan))


def test_sigmoid_does_not_overflow():
    with np.errstate(over="raise"):
        values = sigmoid(np.array([-1000.0, 0.0, 1000.0]))
    np.testing.assert_allclose(values, [0.0, 0.5, 1.0])
