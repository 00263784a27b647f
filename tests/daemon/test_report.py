"""The report's statistics, experiments' building blocks and the NSGA-II archive
(``paretochair report``; the whole ``--quick`` report runs in ``.ci/report-quick``)."""

from __future__ import annotations

import numpy as np
import pytest

from paretochair.daemon.report.anthrax import action_shares, with_outbreak_count
from paretochair.daemon.report.budget import FULL, QUICK
from paretochair.daemon.report.runs import ArchiveCallback, AsPymooProblem, run_nsga2
from paretochair.daemon.report.shuttle import MOVE_MAX, perturbed_course
from paretochair.daemon.report.stats import (
    a12,
    attainment_difference,
    compare,
    holm,
    hypervolume,
    median_ci,
    slope_ci,
)
from paretochair.policies.evolve.config import RunConfig
from paretochair.policies.evolve.fsc_problem import FSCProblem
from paretochair.policies.evolve.testproblems import ZDT1
from paretochair.policies.fsc import FSCEvaluator
from paretochair.policies.mrpomdp import load_model
from paretochair.sim.world import Box, load_world


def test_holm_adjusts_step_down_and_keeps_input_order():
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])


def test_a12_counts_wins_and_half_ties():
    assert a12([3, 4, 5], [0, 1, 2]) == 1.0
    assert a12([0, 1, 2], [3, 4, 5]) == 0.0
    assert a12([1, 1], [1, 1]) == 0.5
    assert a12([1, 2], [1, 0]) == pytest.approx((1.5 + 2) / 4)


def test_compare_of_identical_samples_is_no_evidence():
    c = compare("same", [1.0, 1.0, 1.0], [1.0, 1.0, 1.0])
    assert c.p == 1.0
    assert c.a12 == 0.5


def test_median_ci_brackets_the_median_and_is_reproducible():
    x = np.random.default_rng(1).normal(0.3, 0.05, 400)
    first = median_ci(x, np.random.default_rng(7))
    again = median_ci(x, np.random.default_rng(7))
    assert first == again
    med, low, high = first
    assert low <= med <= high
    assert high - low < 0.05


def test_slope_ci_recovers_a_known_line():
    rng = np.random.default_rng(3)
    xs = [rng.normal(k, 0.1, 50) for k in range(7)]
    ys = [-1.5 * x + 2 + rng.normal(0, 0.05, 50) for x in xs]
    slope, intercept, low, high = slope_ci(xs, ys, np.random.default_rng(4))
    assert slope == pytest.approx(-1.5, abs=0.05)
    assert intercept == pytest.approx(2.0, abs=0.1)
    assert low <= slope <= high


def test_eaf_difference_favours_the_better_runs():
    better = [np.array([[0.0, 1.0], [1.0, 0.0]])] * 2
    worse = [np.array([[0.5, 1.5], [1.5, 0.5]])] * 2
    diff = attainment_difference(better, worse)
    assert diff.shape[1] == 5
    assert (diff[:, 4] > 0).any()
    assert not (diff[:, 4] < 0).any()


def test_action_shares_of_a_constant_controller():
    model = load_model("anthrax")
    problem = FSCProblem(model, 1)
    declare = model.actions.index("declare")
    genome = np.full(problem.spec.n_params, 0.0)
    genome[: model.n_actions] = -10.0
    genome[declare] = 10.0
    shares = action_shares(model, problem, genome)
    assert shares.sum() == pytest.approx(1.0)
    assert shares[declare] > 0.999


def test_outbreak_count_adds_an_objective_and_keeps_the_others():
    model = load_model("anthrax")
    counted = with_outbreak_count(model)
    assert counted.objective_names == (*model.objective_names, "outbreaks")
    problem = FSCProblem(model, 1)
    wait = model.actions.index("wait")
    genome = np.full(problem.spec.n_params, -10.0)
    genome[wait] = 10.0
    plain = FSCEvaluator(model, problem.spec).expected_totals(genome, 1000)
    more = FSCEvaluator(counted, FSCProblem(counted, 1).spec).expected_totals(genome, 1000)
    assert more[:3] == pytest.approx(plain)
    # never declaring: an outbreak takes 6 days, one starts on 1 % of the normal days
    assert more[3] == pytest.approx(1000 / (100 + 5), rel=0.05)


def test_perturbed_course_moves_obstacles_at_most_the_limit():
    world = load_world("shuttle-run-noisy")
    moved, what = perturbed_course(world, np.random.default_rng(11))
    again, _ = perturbed_course(world, np.random.default_rng(11))
    assert moved == again
    assert moved.noise.actuation_gain[1] < world.noise.actuation_gain[1]
    assert "corridor width" in what
    interior = [
        (a, b)
        for a, b in zip(world.obstacles, moved.obstacles, strict=True)
        if isinstance(a, Box) and max(a.size) < 3.0
    ]
    assert len(interior) == 3
    for before, after in interior:
        assert isinstance(after, Box)
        # the move is at most MOVE_MAX beyond the corridor's scaling (≤ 10 % of 1.5 m)
        dx = after.center[0] - before.center[0]
        dy = after.center[1] - before.center[1]
        assert np.hypot(dx, dy) <= MOVE_MAX + 0.1 * 1.5 + 1e-9


def test_nsga2_archive_holds_everything_it_evaluated():
    problem = ZDT1()
    reference = np.full(2, 1.1)
    config = RunConfig(problem="zdt1", seed=2, evaluations=400, population=20)
    run = run_nsga2(problem, config, reference)
    assert run.evaluations >= 400
    assert run.hypervolume == pytest.approx(hypervolume(run.front, reference))
    # the archive's hypervolume never falls as the run goes on
    assert np.all(np.diff(run.curve[:, 1]) >= -1e-12)
    assert run.curve[-1, 1] == pytest.approx(run.hypervolume)


def test_budgets_state_their_totals():
    full = FULL.estimate_seconds()
    assert 60 * 60 < sum(full.values()) < 3 * 60 * 60
    assert sum(QUICK.estimate_seconds().values()) < 4 * 60
    assert FULL.anthrax_seeds == 15
    assert FULL.shuttle_seeds == 5
    assert FULL.anthrax_evaluations == 50_000
    assert FULL.shuttle_evaluations == 25_000


def test_archive_callback_sees_every_evaluation_once():
    from pymoo.algorithms.moo.nsga2 import NSGA2  # noqa: PLC0415
    from pymoo.optimize import minimize  # noqa: PLC0415

    archive = ArchiveCallback()
    done = minimize(
        AsPymooProblem(ZDT1(), 1), NSGA2(pop_size=20), ("n_eval", 400), seed=1, callback=archive
    )
    assert sum(len(f) for f in archive.f) == done.algorithm.evaluator.n_eval == 400
    assert archive.evaluations == list(range(20, 401, 20))
