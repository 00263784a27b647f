"""``paretochair demo``: the shipped set drives the simulated chair through three preferences."""

from __future__ import annotations

import matplotlib.image as mpimg
import numpy as np

from paretochair.daemon.cli import main
from paretochair.sim.trajectory import load_trajectory


def test_demo_switches_policies_and_writes_its_pictures(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--minutes", "0.5", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    rows = {line.split()[0]: line.split() for line in text.splitlines() if line.strip()}
    assert {"frugal", "fast", "balanced", "total"} <= rows.keys()
    # the fast preference picks a different policy than the frugal one, and drives faster
    assert rows["fast"][1] != rows["frugal"][1]
    assert float(rows["fast"][3]) > float(rows["frugal"][3])
    traj = load_trajectory(out / "trajectory.csv")
    assert len(traj) == 3 * 600 + 1  # 0.5 min at 20 Hz per phase, plus the start
    for name in ("course.png", "speed.png"):
        image = mpimg.imread(out / name)
        assert image.shape[0] > 100
        assert np.ptp(image[..., :3]) > 0.5  # not blank


def test_demo_refuses_a_broken_set_file_naming_it(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert main(["demo", "--set", str(bad), "--out", str(tmp_path)]) == 1
    assert "bad.json" in capsys.readouterr().err
