"""Constrained domination, sorting, crowding and duplicates against brute force."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from paretochair.policies.evolve.dominance import (
    constrained_ranks,
    crowding_distance,
    dominated_by,
    dominates,
    duplicates,
    unique_nondominated,
)


def brute_dominates(fa, ca, fb, cb) -> bool:
    if ca > 0 or cb > 0:
        return ca < cb if (ca > 0 and cb > 0) else ca <= 0 < cb
    return bool(np.all(fa <= fb) and np.any(fa < fb))


def brute_ranks(f, cv) -> np.ndarray:
    n = len(f)
    ranks = np.full(n, -1)
    remaining = set(range(n))
    level = 0
    while remaining:
        front = [
            i
            for i in remaining
            if not any(brute_dominates(f[j], cv[j], f[i], cv[i]) for j in remaining if j != i)
        ]
        for i in front:
            ranks[i] = level
            remaining.discard(i)
        level += 1
    return ranks


def brute_crowding(f, ranks) -> np.ndarray:
    d = np.zeros(len(f))
    for r in np.unique(ranks):
        idx = np.flatnonzero(ranks == r)
        if len(idx) <= 2:
            d[idx] = np.inf
            continue
        for j in range(f.shape[1]):
            order = idx[np.argsort(f[idx, j], kind="stable")]
            span = f[order[-1], j] - f[order[0], j]
            if span > 0:
                d[order[0]] = d[order[-1]] = np.inf
                d[order[1:-1]] += (f[order[2:], j] - f[order[:-2], j]) / span
    return d


# Small integer grids make ties, duplicates and zero ranges common.
points = st.integers(1, 25).flatmap(
    lambda n: st.tuples(
        arrays(np.float64, (n, 2), elements=st.integers(0, 4).map(float)),
        arrays(np.float64, (n,), elements=st.sampled_from([0.0, 0.0, 0.0, 1.0, 2.5])),
    )
)
points3 = st.integers(1, 20).flatmap(
    lambda n: st.tuples(
        arrays(np.float64, (n, 3), elements=st.integers(0, 3).map(float)),
        arrays(np.float64, (n,), elements=st.sampled_from([0.0, 0.0, 1.0])),
    )
)


@settings(max_examples=150, deadline=None)
@given(points | points3)
def test_ranks_match_brute_force_constrained_sorting(data):
    f, cv = data
    np.testing.assert_array_equal(constrained_ranks(f, cv), brute_ranks(f, cv))


@settings(max_examples=150, deadline=None)
@given(points | points3)
def test_crowding_matches_the_per_front_definition(data):
    f, cv = data
    ranks = constrained_ranks(f, cv)
    np.testing.assert_array_equal(crowding_distance(f, ranks), brute_crowding(f, ranks))


def test_crowding_survives_a_zero_range_and_never_divides_by_zero():
    f = np.array([[0.0, 1.0], [1.0, 1.0], [2.0, 1.0], [3.0, 1.0]])  # f2 constant
    with np.errstate(all="raise"):
        d = crowding_distance(f, np.zeros(4, dtype=np.int64))
    assert np.isinf(d[0])
    assert np.isinf(d[3])
    np.testing.assert_allclose(d[1:3], [2.0 / 3.0, 2.0 / 3.0])


@settings(max_examples=150, deadline=None)
@given(points | points3)
def test_dominates_and_dominated_by_agree_with_brute_force(data):
    f, cv = data
    for i in range(len(f)):
        expected = [brute_dominates(f[i], cv[i], f[j], cv[j]) for j in range(len(f))]
        np.testing.assert_array_equal(dominates(f[i], cv[i], f, cv), expected)
        expected_by = [brute_dominates(f[j], cv[j], f[i], cv[i]) for j in range(len(f))]
        np.testing.assert_array_equal(dominated_by(f[i], cv[i], f, cv), expected_by)


def test_feasible_beats_infeasible_whatever_the_objectives():
    worse_but_feasible = np.array([10.0, 10.0])
    better_but_infeasible = np.array([[0.0, 0.0]])
    assert dominates(worse_but_feasible, 0.0, better_but_infeasible, np.array([0.1]))[0]
    assert not dominates(better_but_infeasible[0], 0.1, worse_but_feasible[None], np.zeros(1))[0]


def test_duplicates_use_a_relative_tolerance():
    f = np.array([1e6, 0.0])
    others = np.array([[1e6 * (1 + 1e-12), 1e-12], [1e6 * (1 + 1e-6), 0.0], [1e6, 1e-6]])
    np.testing.assert_array_equal(
        duplicates(f, 0.0, others, np.zeros(3), 1e-9), [True, False, False]
    )
    np.testing.assert_array_equal(duplicates(f, 0.0, others[:1], np.zeros(1), 0.0), [False])


@settings(max_examples=100, deadline=None)
@given(points | points3)
def test_unique_nondominated_keeps_one_of_each_nondominated_point(data):
    f, cv = data
    keep = unique_nondominated(f, cv, 0.0)
    ranks = brute_ranks(f, cv)
    assert set(keep) <= set(np.flatnonzero(ranks == 0))
    kept = {(tuple(f[i]), cv[i]) for i in keep}
    assert len(kept) == len(keep)  # no duplicates
    assert kept == {(tuple(f[i]), cv[i]) for i in np.flatnonzero(ranks == 0)}
