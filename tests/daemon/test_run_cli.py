"""``paretochair run``: the daemon from the command line, with and without --sim."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time

from paretochair.daemon.audit import read_audit
from paretochair.daemon.cli import main
from paretochair.drivers.bus import BusConfig
from paretochair.sim.hil import HilConfig, HilNode
from paretochair.sim.world import load_world

from .rig import write_config


def test_run_with_the_simulated_chair_drives_for_its_duration(tmp_path, capsys):
    config = write_config(tmp_path)
    code = main(
        [
            "run",
            "--config",
            str(config),
            "--sim",
            "shuttle-run",
            "--sim-speed",
            "max",
            "--joystick",
            "drive-to-goal",
            "--duration",
            "6",
        ]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "shuttle-run:" in out
    assert "steps" in out


def test_simulator_options_without_sim_are_refused(tmp_path, capsys):
    config = write_config(tmp_path)
    assert main(["run", "--config", str(config), "--sim-speed", "max"]) == 1
    assert "--sim-speed need --sim WORLD" in capsys.readouterr().err


def test_a_bad_config_exits_1_naming_the_file_and_key(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("version: 1\nlimits: l.yaml\nenvelope: {v_max: fast}\n")
    assert main(["run", "--config", str(bad)]) == 1
    err = capsys.readouterr().err
    assert "bad.yaml: envelope.v_max" in err


#: What the daemon's process never needs: the JIT (the hardened unit forbids writable-
#: executable memory), and what only other commands use (every module costs start-up
#: time, seconds each under the VM tier's emulation).
NOT_IN_THE_DAEMON = (
    "numba",
    "llvmlite",
    "scipy",
    "pymunk",
    "matplotlib",
    "paretochair.policies.evolve.engine",
    "paretochair.daemon.report",
)


def test_the_daemon_without_sim_loads_no_jit_and_stops_on_sigterm(tmp_path):
    config = write_config(tmp_path)
    script = (
        "import sys\n"
        "from paretochair.daemon.cli import main\n"
        f"code = main(['run', '--config', {str(config)!r}])\n"
        f"print([m for m in {NOT_IN_THE_DAEMON!r} if m in sys.modules], code)\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    latch = tmp_path / "state" / "estop-latch.json"  # written once the daemon is built
    try:
        deadline = time.monotonic() + 60
        while not latch.exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        time.sleep(1.0)  # the loop runs; the signal handlers are in place
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert out.split() == ["[]", "0"]


def _sim_clock_config(tmp_path, bus):
    return write_config(tmp_path, bus=bus)


def test_sim_clock_is_refused_on_a_bus_that_could_be_a_chairs(tmp_path, capsys):
    config = _sim_clock_config(tmp_path, {"interface": "socketcan", "channel": "can0"})
    assert main(["run", "--config", str(config), "--sim-clock"]) == 1
    err = capsys.readouterr().err
    assert "--sim-clock is for simulation only: bus socketcan 'can0'" in err
    config = _sim_clock_config(tmp_path, {"interface": "virtual", "channel": "x"})
    assert main(["run", "--config", str(config), "--sim-clock", "--sim", "shuttle-run"]) == 1
    assert "--sim-clock and --sim exclude each other" in capsys.readouterr().err


def test_sim_clock_ticks_on_an_external_simulators_clock_frames(tmp_path):
    # the simulated chair as another node on the bus (a thread here: virtual is in-process)
    channel = f"sim-clock-{time.monotonic_ns()}-bus"
    config = _sim_clock_config(tmp_path, {"interface": "virtual", "channel": channel})
    node = HilNode(load_world("shuttle-run"), BusConfig(interface="virtual", channel=channel),
                   HilConfig(speed=1.0))  # fmt: skip
    stop = threading.Event()
    ended: list[float] = []
    thread = threading.Thread(target=lambda: node.run(duration=20.0, stop=stop))
    try:
        thread.start()
        code = main(["run", "--config", str(config), "--sim-clock", "--duration", "2"])
        ended.append(node.summary().steps * node.dt)
    finally:
        stop.set()
        thread.join(30)
        node.close()
    assert code == 0
    summary = node.summary()
    # it stopped on simulated time (2 s and its hold ramp), long before the node's 20 s
    assert 2.0 <= ended[0] < 15.0
    # and it commanded the node at the command rate of the simulated clock: 50 per s
    assert summary.commands_received >= 50
    stops = [r for r in read_audit(tmp_path / "state" / "audit.jsonl").records
             if r.event == "shutdown"]  # fmt: skip
    assert [r.fields["reason"] for r in stops] == ["duration over"]
    at = stops[0].t
    assert at is not None
    assert 2.0 <= at < 2.1  # the daemon's audit clock is the simulated one
