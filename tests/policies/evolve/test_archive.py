"""The external archive keeps exactly the non-dominated solutions offered to it."""

from __future__ import annotations

import moocore
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from paretochair.policies.evolve.archive import Archive, hypervolume
from paretochair.policies.evolve.dominance import unique_nondominated

offers = st.integers(1, 40).flatmap(
    lambda n: st.tuples(
        arrays(np.float64, (n, 2), elements=st.integers(0, 6).map(float)),
        arrays(np.float64, (n, 1), elements=st.sampled_from([0.0, 0.0, 0.0, 0.5, 2.0])),
    )
)


@settings(max_examples=150, deadline=None)
@given(offers)
def test_archive_equals_the_unique_nondominated_set_of_everything_offered(data):
    f, v = data
    archive = Archive(n_var=1, n_obj=2, n_con=1, tolerance=0.0)
    for i in range(len(f)):
        archive.add(np.array([float(i)]), f[i], v[i])
    expected = unique_nondominated(f, v.sum(axis=1), 0.0)
    # Same objective vectors; the first offered copy of each is the one kept.
    assert sorted(map(tuple, archive.objectives)) == sorted(map(tuple, f[expected]))
    np.testing.assert_array_equal(np.sort(archive.genomes[:, 0]), np.sort(expected.astype(float)))


feasible_offers = st.integers(1, 60).flatmap(
    lambda n: arrays(np.float64, (n, 3), elements=st.integers(0, 5).map(float))
)


@settings(max_examples=150, deadline=None)
@given(feasible_offers)
def test_unconstrained_archive_equals_the_unique_nondominated_set(f):
    archive = Archive(n_var=1, n_obj=3, n_con=0, tolerance=1e-9)
    for i in range(len(f)):
        archive.add(np.array([float(i)]), f[i], np.zeros(0))
    expected = unique_nondominated(f, np.zeros(len(f)), 1e-9)
    np.testing.assert_array_equal(np.sort(archive.genomes[:, 0]), expected.astype(float))


def test_hypervolume_counts_only_feasible_members_inside_the_reference_box():
    archive = Archive(n_var=1, n_obj=2, n_con=1, tolerance=0.0)
    archive.add(np.zeros(1), np.array([0.5, 0.5]), np.zeros(1))
    assert archive.hypervolume(np.array([1.0, 1.0])) == 0.25
    archive.add(np.zeros(1), np.array([2.0, 0.1]), np.zeros(1))  # beyond the box in f1
    assert archive.hypervolume(np.array([1.0, 1.0])) == 0.25
    infeasible_only = Archive(n_var=1, n_obj=2, n_con=1, tolerance=0.0)
    infeasible_only.add(np.zeros(1), np.array([0.0, 0.0]), np.array([1.0]))
    assert infeasible_only.hypervolume(np.array([1.0, 1.0])) == 0.0


def test_hypervolume_agrees_with_moocore():
    rng = np.random.default_rng(3)
    f = rng.random((200, 3))
    ref = np.full(3, 1.1)
    keep = moocore.is_nondominated(f)
    assert hypervolume(f, ref) == float(moocore.hypervolume(f[keep], ref=ref))
