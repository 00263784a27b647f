"""``paretochair demo``: the daemon drives the simulated chair over CAN through three presets."""

from __future__ import annotations

import matplotlib.image as mpimg
import numpy as np
import pytest

from paretochair.daemon.cli import main
from paretochair.daemon.commands.demo import PHASES, Frames, read_frames, shipped_set_path
from paretochair.policies.selector import NearestSelector
from paretochair.policies.setfile import read_set
from paretochair.sim.trajectory import Trajectory, load_trajectory
from paretochair.sim.world import load_world


def test_demo_drives_through_the_daemon_and_reads_everything_back_from_the_bus(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--minutes", "0.5", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    rows = {line.split()[0]: line.split() for line in text.splitlines() if line.strip()}
    assert {"careful", "fast", "balanced", "total"} <= rows.keys()
    pset = read_set(shipped_set_path())
    for preset in PHASES:
        expected = NearestSelector().select(pset, preset.target).index
        assert rows[preset.name][1] == str(expected)  # from the daemon's status frames
    assert rows["total"][-1] == "0"  # no contact, by the simulator's ground truth
    assert "motor command time-outs 0" in text
    # the frame log holds what crossed the bus: commands at the 20 ms command period
    frames = read_frames(out / "frames.blf")
    t = frames.commands[:, 0]
    assert np.median(np.diff(t)) == pytest.approx(0.02)
    assert frames.status
    traj = load_trajectory(out / "trajectory.csv")
    assert traj.t[-1] > 3 * 30.0
    for name in ("course.png", "speed.png"):
        image = mpimg.imread(out / name)
        assert image.shape[0] > 100
        assert np.ptp(image[..., :3]) > 0.5  # not blank


@pytest.mark.slow
def test_the_whole_demo_drives_every_preset_round_the_course_in_the_sets_order(tmp_path, capsys):
    # ``make demo`` as a newcomer runs it (three 3-minute phases, the shipped set): every
    # preset's policy completes legs with no contact, and the median speeds the daemon
    # drives come in the order of the laps the set predicts for those policies (issue #9).
    # The balanced phase once wedged for good behind a phantom of the side memory.
    assert main(["demo", "--out", str(tmp_path / "demo")]) == 0
    text = capsys.readouterr().out
    rows = {line.split()[0]: line.split() for line in text.splitlines() if line.strip()}
    pset = read_set(shipped_set_path())
    laps_column = [o.name for o in pset.objectives].index("laps")
    predicted, driven = [], []
    for preset in PHASES:
        _, policy, legs, median, _, contacts = rows[preset.name]
        assert int(legs) >= 2, f"{preset.name}: {legs} legs"
        assert contacts == "0"
        predicted.append(pset.values[int(policy), laps_column])
        driven.append(float(median))
    assert np.argsort(predicted).tolist() == np.argsort(driven).tolist()
    assert "motor command time-outs 0" in text


def test_demo_refuses_a_broken_set_file_naming_it(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert main(["demo", "--set", str(bad), "--out", str(tmp_path)]) == 1
    assert "bad.json" in capsys.readouterr().err


def test_the_legs_of_a_phase_are_the_simulators_not_a_drifting_dead_reckoning():
    # odometry that says the chair stood still at the start while the simulator saw it
    # reach a goal every 10 s: dead reckoning would count 0 legs (a 13-minute phase of the
    # report's switching run counted 4 of some 30 that way)
    world = load_world("shuttle-run")
    t = np.arange(0.0, 60.0, 0.05)
    frames = Frames(np.column_stack([t, 0 * t, 0 * t]), np.zeros((0, 4)), [])
    truth_t = np.arange(0.0, 60.0, 0.02)
    zeros = np.zeros_like(truth_t)
    truth = Trajectory(
        t=truth_t,
        x=zeros,
        y=zeros,
        theta=zeros,
        v=zeros,
        omega=zeros,
        contact=np.zeros(len(truth_t), dtype=bool),
        lap=(truth_t // 10.0).astype(np.int64),
    )
    traj = frames.trajectory(world, truth)
    np.testing.assert_array_equal(traj.lap, (t // 10.0).astype(np.int64))
    assert np.all(traj.x == world.start.x)  # the path itself stays the dead-reckoned one
