"""Thinning the final set to N policies by greedy hypervolume contribution."""

from __future__ import annotations

import moocore
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from paretochair.policies.evolve.output import thin

REF = np.array([1.1, 1.1])


def _front(n: int) -> np.ndarray:
    x = np.linspace(0.0, 1.0, n)
    return np.stack([x, 1.0 - np.sqrt(x)], axis=1)  # ZDT1's front, minimisation


def test_keeps_the_requested_count_and_both_extremes():
    points = _front(50)
    kept = thin(points, np.zeros(50), REF, 7)
    assert len(kept) == 7
    assert list(kept) == sorted(kept)
    assert 0 in kept
    assert 49 in kept


def test_greedy_thinning_beats_an_even_index_subsample():
    rng = np.random.default_rng(0)
    x = np.sort(rng.uniform(0, 1, 60) ** 3)  # crowded near x = 0
    points = np.stack([x, 1.0 - np.sqrt(x)], axis=1)
    kept = thin(points, np.zeros(60), REF, 8)
    even = np.linspace(0, 59, 8).round().astype(int)
    assert moocore.hypervolume(points[kept], ref=REF) > moocore.hypervolume(points[even], ref=REF)


def test_infeasible_points_go_first_most_violating_first():
    points = _front(6)
    violation = np.array([0, 0.5, 0, 0.2, 0, 0])
    kept = thin(points, violation, REF, 5)
    assert 1 not in kept
    assert 3 in kept
    kept = thin(points, violation, REF, 4)
    assert 1 not in kept
    assert 3 not in kept


def test_nothing_removed_when_already_small():
    points = _front(4)
    assert list(thin(points, np.zeros(4), REF, 10)) == [0, 1, 2, 3]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(3, 30), st.integers(2, 10))
def test_thinned_hypervolume_never_exceeds_the_full_sets(seed, n, size):
    rng = np.random.default_rng(seed)
    points = rng.uniform(0, 1, (n, 3))
    kept = thin(points, np.zeros(n), np.full(3, 1.1), size)
    assert len(kept) == min(n, size)
    full = moocore.hypervolume(points, ref=np.full(3, 1.1))
    assert moocore.hypervolume(points[kept], ref=np.full(3, 1.1)) <= full + 1e-12
