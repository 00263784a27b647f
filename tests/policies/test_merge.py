"""Merging Pareto sets under Deb's constrained domination."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from paretochair.policies.errors import ParetoSetError
from paretochair.policies.merge import NamedSet, constrained_nondominated, merge_sets
from paretochair.policies.objectives import Objective, signs
from paretochair.policies.paretoset import ChairLimits
from paretochair.policies.rnn import RNNSpec
from paretochair.policies.setfile import digest

from .setgen import fsc_set, shuttle_set


def dominates(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.all(a <= b) and np.any(a < b))


@settings(max_examples=60, deadline=None)
@given(
    seeds=st.lists(st.integers(0, 10_000), min_size=1, max_size=3),
    infeasible=st.sampled_from([0.0, 0.3, 0.9]),
)
def test_merge_keeps_exactly_the_feasible_non_dominated_policies(seeds, infeasible):
    inputs = [
        NamedSet(f"s{i}.json", shuttle_set(seed=s, n=10, infeasible=infeasible))
        for i, s in enumerate(seeds)
    ]
    merged = merge_sets(inputs, code_version="t", created="now")
    pool = np.concatenate([s.pset.values for s in inputs]) * signs(merged.objectives)
    cv = np.concatenate([s.pset.violations for s in inputs]).sum(axis=1)
    kept = merged.values * signs(merged.objectives)
    if np.any(cv == 0):
        assert np.all(merged.violations == 0)
        feasible_pool = pool[cv == 0]
        for row in kept:  # nothing in the inputs beats a kept policy
            assert not any(dominates(other, row) for other in feasible_pool)
        for row in feasible_pool:  # every input policy is matched or beaten
            assert any(dominates(k, row) or np.array_equal(k, row) for k in kept)
    else:
        assert np.all(merged.violations.sum(axis=1) == cv.min())
    assert len({tuple(r) for r in kept.tolist()}) == len(merged)  # no duplicates
    assert merged.provenance.evaluations == sum(s.pset.provenance.evaluations for s in inputs)


def test_merging_a_set_with_itself_removes_duplicates_and_records_inputs():
    a = shuttle_set(seed=3, n=20)
    merged = merge_sets([NamedSet("a.json", a), NamedSet("b.json", a)], created="2024-06-01")
    alone = merge_sets([NamedSet("a.json", a)])
    assert len(merged) == len(alone)
    np.testing.assert_array_equal(merged.params, alone.params)  # first occurrences kept
    record = merged.provenance.config["merge"]
    assert [i["name"] for i in record["inputs"]] == ["a.json", "b.json"]
    assert record["inputs"][0]["sha256"] == digest(a)
    assert record["inputs"][0]["provenance"]["seed"] == 3
    assert record["kept"] == len(merged)
    assert merged.provenance.seed == 3
    assert merged.provenance.created == "2024-06-01"
    assert merged.provenance.problem == "shuttle-run"


def test_all_infeasible_keeps_the_least_violating():
    flags = np.array([[3.0], [1.0], [1.0], [2.0]])
    a = shuttle_set(n=4)
    a = replace(a, violations=flags)
    merged = merge_sets([NamedSet("a", a)])
    assert merged.violations.ravel().tolist() == [1.0, 1.0]
    np.testing.assert_array_equal(merged.params, a.params[1:3])


def test_constrained_nondominated_on_a_hand_example():
    f = np.array([[1, 5], [2, 2], [5, 1], [3, 3], [2, 2], [0, 0]], dtype=float)
    cv = np.array([0, 0, 0, 0, 0, 1.0])  # the best point is infeasible
    assert constrained_nondominated(f, cv).tolist() == [True, True, True, False, False, False]


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda s: fsc_set(), "policy kind fsc vs rnn"),
        (
            lambda s: replace(s, spec=RNNSpec(n_hidden=5), params=np.zeros((len(s), 60))),
            "rnn spec n_hidden 5 vs 4",
        ),
        (
            lambda s: replace(
                s,
                objectives=(
                    s.objectives[0],
                    Objective("power", "max", "J", "energy spent driving"),
                    s.objectives[2],
                ),
            ),
            r"objective 1 \(power\): sense 'max' vs 'min'",
        ),
        (lambda s: replace(s, control_period=0.02), "control period 0.02 vs 0.05"),
        (lambda s: replace(s, limits=ChairLimits(v_max=1.0)), "chair limits"),
        (
            lambda s: replace(s, provenance=replace(s.provenance, problem="other")),
            "problem 'other'",
        ),
        (
            lambda s: replace(s, provenance=replace(s.provenance, world_sha256="cd" * 32)),
            "different worlds",
        ),
        (lambda s: replace(s, constraints=(), violations=np.zeros((len(s), 0))), "0 constraints"),
    ],
)
def test_merge_refuses_sets_that_differ_naming_the_difference(change, match):
    a = shuttle_set(n=5)
    b = change(shuttle_set(seed=1, n=5))
    with pytest.raises(ParetoSetError, match="cannot merge b.json with a.json: .*" + match):
        merge_sets([NamedSet("a.json", a), NamedSet("b.json", b)])


def test_merge_needs_an_input():
    with pytest.raises(ParetoSetError, match="at least one"):
        merge_sets([])
