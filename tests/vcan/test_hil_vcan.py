"""``paretochair sim run`` as a real process on vcan0, commanded by this one over SocketCAN.

One process only (Python takes ~20 s to start inside the TCG VM). The test plays the
daemon: it ticks on the simulator's clock frames (use_sim_time) and sends a velocity
command every 20 ms of simulated time until t = 2 s, then falls silent like a dead
daemon. The chair's odometry on the bus must show the commanded speed, then the motor
controller's own time-out ramp to standstill; the simulator's error-frame fault must
reach this process's receiver as an error-passive bus.
"""

from __future__ import annotations

import itertools
import subprocess
import sys
import threading
from typing import Any

from paretochair.drivers.bus import BusConfig, open_bus
from paretochair.drivers.e2e import E2EConfig
from paretochair.drivers.health import BusState
from paretochair.drivers.messages import Mode, Odometry, SimClock, VelocityCommand
from paretochair.drivers.receiver import Receiver, ReceiverConfig, Stamped
from paretochair.drivers.writer import CommandWriter

WAIT = 300.0  # the VM is slow; a bound, never a timing assertion
SPEED = 0.5  # half real time: room for this process's reactions under TCG
COMMAND_UNTIL = 2.0  # simulated seconds
V = 0.4


def test_sim_run_process_drives_on_commands_and_brakes_when_they_stop(vcan_channel):
    sim = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "paretochair.daemon",
            "sim",
            "run",
            "--world",
            "shuttle-run",
            "--interface",
            "socketcan",
            "--channel",
            vcan_channel,
            "--speed",
            str(SPEED),
            "--duration",
            "4",
            "--fault",
            "error-frames@3:0.3,class=passive",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lock = threading.Lock()
    odometry: list[tuple[float, Odometry]] = []
    clock = {"t": -1.0, "last_command": -1.0}
    try:
        assert sim.stdout is not None
        assert sim.stderr is not None
        ready = sim.stdout.readline()
        assert ready.startswith("running shuttle-run on socketcan"), ready + sim.stderr.read()
        with open_bus(BusConfig(interface="socketcan", channel=vcan_channel)) as bus:
            writer = CommandWriter(bus)

            def on_accept(name: str, stamped: Stamped[Any]) -> None:
                # the reader thread: the "daemon" reacts to each clock tick at once
                with lock:
                    if name == SimClock.MESSAGE:
                        t = stamped.value.time
                        clock["t"] = t
                        if t < COMMAND_UNTIL and t - clock["last_command"] >= 0.02 - 1e-6:
                            writer.send(VelocityCommand(V, 0.0, Mode.MANUAL, True))
                            clock["last_command"] = t
                    elif name == Odometry.MESSAGE:
                        odometry.append((clock["t"], stamped.value))

            cfg = ReceiverConfig(simulation=True, e2e=E2EConfig(timeout_cycles=None))
            with Receiver(bus, cfg, on_accept=on_accept) as rx:
                out, err = sim.communicate(timeout=WAIT)
                health = rx.snapshot().health
    finally:
        if sim.poll() is None:
            sim.kill()
    assert sim.returncode == 0, err
    with lock:
        seen = list(odometry)
        last_command = clock["last_command"]
    assert 1.9 < last_command < COMMAND_UNTIL
    driving = [o.v for t, o in seen if 1.5 < t < last_command]
    assert driving
    assert all(abs(v - V) <= 2e-3 for v in driving)
    # the motor controller's own time-out: 0.2 s, then a 1 m/s^2 ramp from 0.4 m/s
    braked = [o.v for t, o in seen if t > last_command + 0.2 + V / 1.0 + 0.05]
    assert braked
    assert set(braked) == {0.0}
    ramp = [o.v for t, o in seen if last_command < t <= last_command + 0.7]
    assert all(a >= b for a, b in itertools.pairwise(ramp))
    assert any(0.05 < v < V - 0.05 for v in ramp)  # a ramp, not a jump
    assert "command timeouts 1" in out
    assert f"timeout braking from {V:.3f} m/s" in out
    assert "faults injected 1" in out
    assert health.bus.entered.get(BusState.ERROR_PASSIVE) == 1
    assert health.bus.state is BusState.ACTIVE
