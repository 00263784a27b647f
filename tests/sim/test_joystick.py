"""Scripted joystick users and single-chair drives."""

from __future__ import annotations

import math

import numpy as np
import pytest

from paretochair.policies.rnn import RNNPolicy
from paretochair.sim.drive import JoystickDriver, PolicyDriver, drive
from paretochair.sim.errors import SimError
from paretochair.sim.joystick import (
    USERS,
    DriveToGoalUser,
    NeutralUser,
    RandomUser,
    Surroundings,
    joystick_to_command,
    make_user,
)
from paretochair.sim.pymunk_backend import PymunkBackend
from paretochair.sim.shuttle import ShuttleRules, policy_spec
from paretochair.sim.trajectory import load_trajectory
from paretochair.sim.world import ChairModel, Pose, load_world


def view() -> Surroundings:
    return Surroundings(Pose(0.0, 0.0, 0.0), np.full(40, 4.0), (5.0, 0.0))


def test_joystick_mapping_is_linear_with_rnet_axes():
    chair = ChairModel()
    assert joystick_to_command(0, 100, chair) == pytest.approx((chair.v_max, 0.0))
    assert joystick_to_command(100, 0, chair) == pytest.approx((0.0, -chair.omega_max))  # right
    assert joystick_to_command(-50, -50, chair) == pytest.approx(
        (-chair.v_max / 2, chair.omega_max / 2)
    )
    for bad in (101.0, math.nan):
        with pytest.raises(SimError, match=r"-100\.\.100"):
            joystick_to_command(bad, 0, chair)


def test_random_user_is_seeded_smooth_and_bounded():
    def samples(seed: int) -> np.ndarray:
        user = RandomUser(np.random.default_rng(seed), 0.05, time_constant=2.0, spread=40.0)
        return np.array([user.deflect(view()) for _ in range(4000)])

    a, b, c = samples(1), samples(1), samples(2)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.all(np.abs(a) <= 100)
    # smooth: a step changes a deflection by far less than its spread
    assert np.abs(np.diff(a, axis=0)).max() < 40.0
    # and it does wander over its spread (stationary std 40, time constant 2 s = 40 steps)
    assert 20 < a[:, 0].std() < 60


def test_neutral_user_and_registry():
    assert NeutralUser().deflect(view()) == (0.0, 0.0)
    world = load_world("shuttle-run")
    assert set(USERS) == {"drive-to-goal", "random", "none"}
    assert make_user("none", world).name == "none"
    assert make_user("random", world, np.random.default_rng(0)).name == "random"
    assert make_user("drive-to-goal", world).name == "drive-to-goal"
    with pytest.raises(SimError) as info:
        make_user("joyride", world)
    assert all(name in str(info.value) for name in USERS)
    with pytest.raises(SimError, match="needs a numpy Generator"):
        make_user("random", world)


def test_drive_to_goal_turns_on_the_spot_for_a_target_behind():
    world = load_world("shuttle-run")
    user = DriveToGoalUser(world)
    behind = Surroundings(Pose(6.0, 2.4, 0.0), np.full(40, 4.0), (world.start.x, world.start.y))
    x, y = user.deflect(behind)
    assert y == 0.0
    assert abs(x) == 100.0


def test_drive_to_goal_slows_for_what_the_laser_sees():
    world = load_world("shuttle-run")
    user = DriveToGoalUser(world)
    start = Pose(world.start.x, world.start.y, 0.0)
    clear = user.deflect(Surroundings(start, np.full(40, 4.0), world.goal))
    blocked = user.deflect(Surroundings(start, np.full(40, 0.4), world.goal))
    assert clear[1] > 30
    assert blocked[1] < clear[1] / 2


def test_policy_drive_equals_the_backend_trial(tmp_path):
    world = load_world("shuttle-run")
    spec = policy_spec(world)
    genome = np.random.default_rng(9).uniform(-4, 4, spec.n_params)
    rules = ShuttleRules(steps=150)
    result = drive(
        world, PolicyDriver(RNNPolicy(spec, genome)), 150, trajectory=tmp_path / "run.csv"
    )
    batch = PymunkBackend().run_detailed(
        world, spec, genome[None, :], rules, np.zeros(1, np.uint64), record=True
    )
    assert result.laps == batch.batch.laps[0]
    assert result.contact_steps == batch.batch.contact_steps[0]
    assert result.power == batch.batch.power[0]
    assert result.final_distance == batch.batch.final_distance[0]
    written = load_trajectory(tmp_path / "run.csv")
    np.testing.assert_array_equal(written.x, batch.trajectories[0].x)
    np.testing.assert_array_equal(written.theta, batch.trajectories[0].theta)
    assert written.world_sha256 == world.sha256


def test_neutral_joystick_keeps_the_chair_still():
    world = load_world("pillar-room")
    result = drive(world, JoystickDriver(NeutralUser(), world.chair), 50)
    assert result.power == 0.0
    assert np.all(result.trajectory.x == world.start.x)
