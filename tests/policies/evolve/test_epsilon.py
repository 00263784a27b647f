"""The box ε-Pareto archive: one point per box, ε-coverage, protected extremes, anthrax."""

from __future__ import annotations

import math

import numpy as np
import pytest

from paretochair.daemon.problems import default_registry
from paretochair.policies.errors import EvolutionError
from paretochair.policies.evolve.config import RunConfig
from paretochair.policies.evolve.dominance import nondominated
from paretochair.policies.evolve.epsilon import EpsilonArchive, epsilon_set, problem_resolution
from paretochair.policies.evolve.executors import InlineExecutor
from paretochair.policies.evolve.registry import ProblemOptions
from paretochair.policies.evolve.runner import evolve, operators_from_config, worker_context


def _front(rng, n, m=2):
    """Random mutually non-dominated points (minimisation)."""
    points = rng.dirichlet(np.ones(m), size=4 * n) * (1 + 0.2 * rng.random((4 * n, 1)))
    return points[nondominated(points, np.zeros(len(points)))][:n]


@pytest.mark.parametrize("m", [2, 3])
def test_every_point_is_epsilon_dominated_by_a_member_and_boxes_hold_one_each(m):
    rng = np.random.default_rng(m)
    points = _front(rng, 400, m)
    eps = np.full(m, 0.05)
    chosen = epsilon_set(points, np.zeros(len(points)), eps)
    kept = points[chosen]
    for p in points:  # additive ε-dominance: some member is within ε everywhere
        assert np.any(np.all(kept - eps <= p, axis=1))
    boxes = {tuple(np.floor(k / eps)) for k in kept}
    assert len(boxes) >= len(kept) - m  # one per box, but for the protected extremes
    assert len(kept) < len(points) / 3
    for j in range(m):  # the extremes are there
        assert points[:, j].min() in kept[:, j]
    finer = epsilon_set(points, np.zeros(len(points)), eps / 10)
    assert len(finer) > len(chosen)


def test_within_a_box_the_dominating_point_then_the_one_nearest_the_corner_stays():
    archive = EpsilonArchive([1.0, 1.0])
    assert archive.offer(0, [0.6, 0.6])
    assert archive.offer(1, [0.5, 0.55])  # same box, dominates: replaces
    assert archive.keys == [1]
    assert not archive.offer(2, [0.7, 0.7])  # same box, dominated
    assert not archive.offer(6, [0.1, 0.9])  # same box, neither dominates, farther
    assert archive.offer(3, [0.1, 0.6])  # same box, neither dominates, nearer the corner
    assert archive.keys == [3]
    assert not archive.offer(4, [1.5, 1.5])  # a box the member's box dominates
    assert archive.offer(5, [0.2, -0.5])  # a box that dominates the member's box
    assert archive.keys == [5]
    with pytest.raises(EvolutionError):
        EpsilonArchive([1.0, 0.0])


def _reference_offer(members, eps, key, point):
    """The archive's rule member by member (Laumanns et al.): the oracle of the array form."""
    box = np.floor(point / eps)
    survivors = []
    for member in members:
        _, f, member_box = member
        if np.all(member_box <= box) and np.any(member_box < box):
            return members, False
        if np.array_equal(member_box, box):
            if np.all(f <= point) and np.any(f < point):
                return members, False
            if not (np.all(point <= f) and np.any(point < f)):
                corner = box * eps
                if math.fsum(((point - corner) / eps) ** 2) >= math.fsum(((f - corner) / eps) ** 2):
                    return members, False
            continue
        if np.all(box <= member_box) and np.any(box < member_box):
            continue
        survivors.append(member)
    return [*survivors, (key, point, box)], True


@pytest.mark.parametrize("m", [2, 3])
@pytest.mark.parametrize("seed", range(4))
def test_the_archive_keeps_what_the_member_by_member_rule_keeps(m, seed):
    # coarse grids make shared boxes, equal points and ties common
    rng = np.random.default_rng(seed)
    eps = rng.uniform(0.05, 0.3, m)
    points = np.round(rng.random((300, m)) * rng.choice([1.0, 4.0]), 2)
    archive = EpsilonArchive(eps)
    members: list[tuple[int, np.ndarray, np.ndarray]] = []
    for key, p in enumerate(points):
        members, entered = _reference_offer(members, eps, key, p)
        assert archive.offer(key, p) == entered, key
        assert archive.keys == [k for k, _, _ in members]


def test_without_a_feasible_point_the_least_violating_ones_are_kept():
    f = np.array([[0.0, 1.0], [1.0, 0.0], [0.5, 0.5]])
    np.testing.assert_array_equal(epsilon_set(f, np.array([2.0, 1.0, 1.0]), [0.1, 0.1]), [1, 2])


def test_the_anthrax_model_states_a_resolution_of_a_thousandth_of_the_constant_policies():
    problem, _ = default_registry().build("anthrax", ProblemOptions(nodes=1))
    eps = problem_resolution(problem)
    assert eps is not None
    np.testing.assert_allclose(eps, [2.69989, 0.0980680, 4.0], rtol=1e-5)


@pytest.mark.slow
def test_anthrax_final_set_drops_the_sub_resolution_coin_flippers_and_keeps_the_extremes():
    problem, reference = default_registry().build("anthrax", ProblemOptions(nodes=2))
    config = RunConfig(problem="anthrax", seed=3, evaluations=4000, workers=0, nodes=2)
    operators = operators_from_config(problem, config)
    with InlineExecutor(worker_context(problem, operators)) as executor:
        result = evolve(problem, config, executor, reference_point=reference, operators=operators)
    assert result.archive_values is not None
    assert result.epsilon is not None
    assert len(result.values) < len(result.archive_values)
    # Always declare (fewest deaths) and never declare (no false alarm) are kept.
    for j in (0, 1):
        assert result.archive_values[:, j].min() in result.values[:, j]
    # One member per ε-box, but for the protected extremes.
    boxes = {tuple(b) for b in np.floor(result.values / result.epsilon)}
    assert len(boxes) >= len(result.values) - 3
