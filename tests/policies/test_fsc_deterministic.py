"""Enumerating deterministic FSCs: counts, numbering, exact values, the non-dominated front."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from paretochair.policies.errors import PolicyConfigError
from paretochair.policies.fsc import FSCEvaluator, spec_for
from paretochair.policies.fsc_deterministic import (
    DeterministicFSC,
    controller,
    count_deterministic,
    decode,
    deterministic_values,
    enumerate_front,
    nondominated,
)
from paretochair.policies.mrpomdp import load_model
from paretochair.policies.objectives import Objective, signs

TIGER = load_model("tiger")
ANTHRAX = load_model("anthrax")


def test_counts_are_the_documented_formula():
    assert count_deterministic(2, 4, 2) == 256  # anthrax, 2 nodes: 4^2 * 2^(2*2)
    assert count_deterministic(3, 4, 2) == 46_656
    assert count_deterministic(2, 3, 2) == 144  # tiger
    assert count_deterministic(3, 3, 2) == 19_683
    for n, a, z in ((1, 3, 2), (2, 2, 3), (3, 2, 1)):
        brute = len(list(itertools.product(range(a), repeat=n))) * len(
            list(itertools.product(range(n), repeat=n * z))
        )
        assert count_deterministic(n, a, z) == brute


def test_numbering_is_a_bijection():
    actions, successors = decode(np.arange(144), 2, 3, 2)
    assert actions.shape == (144, 2)
    assert successors.shape == (144, 2, 2)
    keys = {(tuple(a), tuple(s.ravel())) for a, s in zip(actions, successors, strict=True)}
    assert len(keys) == 144
    c = controller(77, 2, 3, 2)
    assert c.actions == tuple(actions[77])
    assert c.successors == tuple(map(tuple, successors[77]))
    with pytest.raises(PolicyConfigError, match=r"in \[0, 144\)"):
        decode([144], 2, 3, 2)


def test_enumerated_values_are_the_exact_values_of_each_controller():
    values = deterministic_values(ANTHRAX, 2, batch_size=50)  # several batches
    spec = spec_for(ANTHRAX, 2)
    evaluator = FSCEvaluator(ANTHRAX, spec)
    for index in (0, 1, 99, 255):
        c = controller(index, 2, 4, 2)
        psi, eta = c.probabilities(spec)
        exact = evaluator.batch_values(psi[None], eta[None])[0]
        np.testing.assert_array_equal(values[index], exact)
        # logits at +/-10 leave ~e^-20 = 2e-9 to each other entry; over the ~1/(1-gamma) =
        # 100 days that matter this moves a value by at most ~3 * 2e-9 * 40 h * 100 ~ 2e-5
        np.testing.assert_allclose(evaluator.values(c.to_genome(spec)), exact, rtol=1e-6, atol=1e-4)


@pytest.mark.parametrize(("model", "n_nodes"), [(TIGER, 2), (TIGER, 3), (ANTHRAX, 2)])
def test_front_is_exactly_the_non_dominated_set(model, n_nodes):
    front = enumerate_front(model, n_nodes)
    every = deterministic_values(model, n_nodes) * signs(model.objectives)  # to minimise
    mine = front.values * signs(model.objectives)
    assert front.count == every.shape[0]
    scale = np.max(np.abs(every), axis=0) * 1e-9
    # nothing enumerated strictly dominates a front point
    for p in mine:
        assert not np.any(np.all(every <= p - scale, axis=1))
    # every enumerated point is matched or dominated by a front point
    for q in every:
        assert np.any(np.all(mine <= q + scale, axis=1))
    # no duplicates on the front
    assert len({tuple(np.round(p / np.maximum(scale, 1e-300))) for p in mine}) == len(front)
    assert np.all(np.diff(front.values[:, 0] * model.objectives[0].sign) >= 0)
    genomes = front.genomes()
    assert genomes.shape == (len(front), front.spec.n_params)
    assert set(np.unique(genomes)) <= {-10.0, 10.0}


def test_front_sizes_for_the_shipped_models():
    # Measured once and kept as a regression check on the models' parameters.
    assert len(enumerate_front(TIGER, 1)) == 2
    assert len(enumerate_front(ANTHRAX, 1)) == 2  # always declare, never declare


def test_refuses_sizes_above_the_limit():
    with pytest.raises(PolicyConfigError, match=r"5,308,416 deterministic FSCs with 4 nodes"):
        enumerate_front(TIGER, 4)
    with pytest.raises(PolicyConfigError, match=r"exceeds the limit of 100"):
        enumerate_front(TIGER, 2, limit=100)


def test_nondominated_keeps_the_first_of_equal_points():
    objectives = (Objective("a", "min"), Objective("b", "max"))
    values = np.array([[1.0, 5.0], [1.0, 5.0 + 1e-13], [2.0, 6.0], [2.0, 4.0], [0.5, 1.0]])
    assert nondominated(values, objectives).tolist() == [0, 2, 4]


def test_deterministic_fsc_validation_and_description():
    spec = spec_for(ANTHRAX, 2)
    c = DeterministicFSC(actions=(3, 0), successors=((1, 0), (0, 0)))
    assert c.describe(spec) == (
        "n0: wait; suspicious -> n1, not-suspicious -> n0\n"
        "n1: declare; suspicious -> n0, not-suspicious -> n0"
    )
    psi, eta = c.probabilities(spec)
    assert psi.tolist() == [[0, 0, 0, 1], [1, 0, 0, 0]]
    assert eta[0, 0].tolist() == [0, 1]
    with pytest.raises(PolicyConfigError, match="successor nodes must lie in"):
        DeterministicFSC(actions=(0,), successors=((1, 0),))
    with pytest.raises(PolicyConfigError, match="one successor row per node"):
        DeterministicFSC(actions=(0, 1), successors=((0, 0),))
    with pytest.raises(PolicyConfigError, match="does not fit a spec with 3 nodes"):
        c.probabilities(spec_for(ANTHRAX, 3))
