"""``paretochair demo``: the daemon drives the simulated chair over CAN through three presets."""

from __future__ import annotations

import matplotlib.image as mpimg
import numpy as np
import pytest

from paretochair.daemon.cli import main
from paretochair.daemon.commands.demo import PHASES, read_frames, shipped_set_path
from paretochair.policies.selector import NearestSelector
from paretochair.policies.setfile import read_set
from paretochair.sim.trajectory import load_trajectory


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
