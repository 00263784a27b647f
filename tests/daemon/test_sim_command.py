"""``paretochair sim drive``, ``render`` and ``warm``, end to end."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading

import numpy as np

from paretochair.daemon.cli import build_parser, main
from paretochair.daemon.commands.sim import control
from paretochair.drivers.bus import BusConfig
from paretochair.sim.hil import HilNode
from paretochair.sim.trajectory import load_trajectory
from paretochair.sim.world import load_world


def test_drive_then_render_writes_a_trajectory_and_a_png(tmp_path, capsys):
    traj = tmp_path / "run.csv"
    code = main(
        [
            "sim",
            "drive",
            "--world",
            "pillar-room",
            "--joystick",
            "drive-to-goal",
            "--steps",
            "600",
            "--until-laps",
            "1",
            "--trajectory",
            str(traj),
        ]
    )
    assert code == 0
    assert "1 laps, 0 contact steps" in capsys.readouterr().out
    loaded = load_trajectory(traj)
    assert loaded.laps == 1
    assert loaded.world == "pillar-room"
    png, speed = tmp_path / "course.png", tmp_path / "speed.png"
    code = main(
        [
            "sim",
            "render",
            "--world",
            "pillar-room",
            "--trajectory",
            str(traj),
            "-o",
            str(png),
            "--speed",
            str(speed),
        ]
    )
    assert code == 0
    import matplotlib.image  # noqa: PLC0415

    for path in (png, speed):
        image = matplotlib.image.imread(path)
        assert image.shape[0] > 100
        assert np.mean(np.any(image[..., :3] < 0.95, axis=-1)) > 0.02


def test_errors_are_one_line_and_exit_1(tmp_path, capsys):
    assert main(["sim", "render", "--world", "atlantis", "-o", str(tmp_path / "x.png")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("paretochair sim: error: no world file 'atlantis'")
    assert not (tmp_path / "x.png").exists()


def test_speed_plot_without_trajectory_is_an_argument_error(tmp_path):
    out = tmp_path / "x.png"
    assert main(["sim", "render", "--world", "shuttle-run", "-o", str(out), "--speed", "s"]) == 2
    assert not out.exists()


def test_sim_is_a_command_group():
    parser = build_parser()
    args = parser.parse_args(["sim", "drive", "--world", "shuttle-run", "--joystick", "random"])
    assert args.sim_command == "drive"
    assert args.joystick == "random"


def test_warm_compiles_the_kernel_and_says_where_it_is_cached(capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("NUMBA_CACHE_DIR", os.environ.get("NUMBA_CACHE_DIR", str(tmp_path)))
    assert main(["sim", "warm"]) == 0
    assert f"numba kernel compiled (cache: {os.environ['NUMBA_CACHE_DIR']})" in (
        capsys.readouterr().out
    )


def test_the_command_line_loads_numba_only_when_a_command_needs_it():
    # the daemon runs under MemoryDenyWriteExecute: importing the CLI must not load a JIT
    code = "import sys, paretochair.daemon.cli; print('numba' in sys.modules)"
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert done.stdout.strip() == "False"


def test_control_actions_act_on_the_node_and_bad_lines_are_answered_not_raised():
    node = HilNode(load_world("shuttle-run"),
                   BusConfig(interface="virtual", channel=f"ctl-{os.getpid()}-bus"))  # fmt: skip
    try:
        assert control(node, "estop press") == "ok estop press"
        assert control(node, "fault drop@0:1,target=Ranges").startswith("ok fault drop@0:1")
        node.run(steps=3)
        assert node.estop_pressed
        # status is taken by the stepping thread between two steps
        stepper = threading.Timer(0.2, lambda: node.run(steps=1))
        stepper.start()
        answer = control(node, "status")
        stepper.join()
        assert answer.startswith("ok status {")
        status = json.loads(answer.removeprefix("ok status "))
        assert status["time"] == 0.03
        assert status["frames_sent"]["SimClock"] == 3
        assert [f.fault.KIND for f in node.summary().faults] == ["drop"]
        assert control(node, "estop release") == "ok estop release"
        node.run(steps=1)
        assert not node.estop_pressed
        for bad, says in [
            ("", "empty line"),
            ("fly away", "is not an action"),
            ("reset soon", "could not convert"),
            ("reset -1", "seconds must be > 0"),
            ("fault drop@x", "drop@x"),
        ]:
            answer = control(node, bad)
            assert answer.startswith("error"), answer
            assert says in answer, answer
    finally:
        node.close()


def test_sim_run_takes_its_actions_from_stdin():
    proc = subprocess.run(
        [sys.executable, "-m", "paretochair.daemon", "sim", "run", "--world", "shuttle-run",
         "--interface", "virtual", "--channel", "stdin-ctl-bus", "--duration", "1.5",
         "--control-stdin"],
        input="estop press\nnonsense\n", capture_output=True, text=True, timeout=120,
        check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "ok estop press\n" in proc.stdout
    assert "error: 'nonsense' is not an action" in proc.stdout
