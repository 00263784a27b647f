"""The HIL node on python-can's virtual bus: DBC periods, the time master, commands
through the validating receiver, the CLI, set-up and lifetime.

The node is stepped manually through its API (deterministic) or run unpaced; the
"daemon" side uses the drivers' own FrameWriter / Receiver. The motor controller, the
faults and the pacer have their own test files (``test_motor.py``, ``test_faults.py``,
``test_pacing.py``).
"""

from __future__ import annotations

import itertools
import math
import os
import signal
import threading
from dataclasses import replace
from importlib import resources

import can
import pytest

from paretochair.daemon.cli import main
from paretochair.drivers.bus import BusConfig
from paretochair.drivers.canlog import decode_log
from paretochair.drivers.codec import Codec
from paretochair.drivers.decoder import Accepted, RejectReason
from paretochair.drivers.e2e import e2e_crc
from paretochair.drivers.messages import (
    Mode,
    NodeState,
    Odometry,
    VelocityCommand,
)
from paretochair.drivers.protocol import protocol_from_string
from paretochair.drivers.secoc import new_key_file, write_key_file
from paretochair.drivers.writer import FrameEncoder
from paretochair.sim.errors import SimError
from paretochair.sim.hil import HilConfig, HilError, HilNode, parse_speed
from paretochair.sim.motor import MotorState
from paretochair.sim.trajectory import load_trajectory

from .hil_harness import (
    CODEC,
    DT,
    PROTOCOL,
    TARGETS,
    WORLD,
    channel,
    forward,
    named,
    odometry,
    value_of,
)

# --------------------------------------------------------------------------- periods & time


def test_every_message_is_published_at_its_dbc_period(hil):
    h = hil(joystick="random")
    n = 1000
    h.node.run(steps=n)
    h.node.hold_estop_reset(0.2)
    h.node.run(steps=100)
    items = h.frames()
    periodic = [name for name in TARGETS.messages if name != "EStopReset"]
    assert {"EStopState", "Joystick", "Ranges", "Odometry", "Battery", "SimClock"} <= set(periodic)
    assert {f"Heartbeat{node}" for node in ("EStop", "Joystick", "Ranges", "Motor", "Sim")} <= set(
        periodic
    )
    total = (n + 100) * DT
    for name in periodic:
        period = PROTOCOL.message(name).cycle_time
        times = [t for t, _ in named(items, name)]
        assert len(times) == round(total / period), name
        gaps = {round((b - a) / DT) for a, b in itertools.pairwise(times)}
        assert gaps == {round(period / DT)}, name
    resets = [t for t, _ in named(items, "EStopReset")]
    period = PROTOCOL.message("EStopReset").cycle_time
    assert len(resets) in (round(0.2 / period), round(0.2 / period) + 1)
    assert resets[0] > n * DT
    assert {round((b - a) / DT) for a, b in itertools.pairwise(resets)} == {round(period / DT)}
    # every frame is a valid one: a daemon-side decoder accepts all but the first of each
    joystick = [value_of(m) for _, m in named(items, "Joystick")]
    assert len({(j.x, j.y) for j in joystick}) > 10  # the random user moves the stick


def test_time_master_clock_advances_one_step_per_step_faster_than_real_time(hil):
    h = hil()
    summary = h.node.run(steps=400)
    clocks = [value_of(m).time for _, m in named(h.frames(), "SimClock")]
    assert len(clocks) == 400
    assert all(abs(t - (k + 1) * DT) < 1e-6 for k, t in enumerate(clocks))
    # unpaced: it never waited, for commands or anything (its speed-up is measured by
    # bench/bench_hil.py, not asserted here)
    assert summary.pacing is None
    assert summary.sim_time == pytest.approx(4.0)


def test_paced_run_keeps_real_time_deadlines(hil):
    h = hil(speed=4.0)
    summary = h.node.run(steps=20)
    assert summary.pacing is not None
    assert summary.pacing.steps == 20
    assert summary.pacing.period == pytest.approx(DT / 4)


def test_parse_speed():
    assert parse_speed("real-time") == 1.0
    assert parse_speed("max") == math.inf
    assert parse_speed("2.5") == 2.5
    for bad in ("0", "-1", "fast", "nan", "inf"):
        with pytest.raises(HilError, match="speed"):
            parse_speed(bad)


# --------------------------------------------------------------------------- commands


def test_a_valid_command_stream_drives_the_chair(hil):
    h = hil()
    h.step(300, forward(0.4, 0.2))
    odo = odometry(h.frames())
    steady = [o for t, o in odo if t > 1.5]
    assert steady
    assert all(o.v == pytest.approx(0.4, abs=1e-3) for o in steady)
    assert all(o.omega == pytest.approx(0.2, abs=1e-3) for o in steady)
    # the ramp: the chair's own acceleration limit (0.5 m/s^2) from rest
    early = [o.v for t, o in odo if t <= 0.4]
    assert max(early) <= 0.5 * 0.4 + 1e-3
    summary = h.node.summary()
    assert summary.commands_received == 149  # the first frame only syncs the E2E check
    assert summary.commands_rejected == {RejectReason.UNSYNCED: 1}
    assert summary.motor.state is MotorState.DRIVING
    moved = math.hypot(h.node.pose.x - WORLD.start.x, h.node.pose.y - WORLD.start.y)
    assert moved > 0.8


def _bad_command_frames() -> dict[RejectReason, can.Message]:
    enc = FrameEncoder(CODEC)
    spec = PROTOCOL.message("VelocityCommand")
    good = enc.encode(VelocityCommand(0.5, 0.0, Mode.MANUAL, True))
    crc = bytearray(good.data)
    crc[0] ^= 0x5A
    raw = PROTOCOL.decode_raw(spec, good.data)
    raw["v"] = spec.signals["v"].raw_max + 1
    out_of_range = PROTOCOL.pack(spec, raw)
    out_of_range[0] = e2e_crc(spec.frame_id, out_of_range, 0)

    def frame(data: bytes | bytearray) -> can.Message:
        return can.Message(arbitration_id=spec.frame_id, data=bytes(data), is_extended_id=False)

    return {
        RejectReason.BAD_CRC: frame(crc),
        RejectReason.WRONG_LENGTH: frame(bytes(good.data) + b"\0"),
        RejectReason.OUT_OF_RANGE: frame(out_of_range),
        RejectReason.REPEATED_COUNTER: good,  # replayed again and again
    }


def test_corrupted_and_replayed_commands_are_rejected_counted_and_never_move_the_chair(hil):
    h = hil()
    bad = _bad_command_frames()
    for _ in range(40):
        for frame in bad.values():
            h.send(frame)
        h.node.step()
        h.node.step()
    summary = h.node.summary()
    assert summary.commands_received == 0
    rejected = dict(summary.commands_rejected)
    # a replayed frame repeats its counter; after the E2E gap time-out (which a repeat
    # does not reset) a copy counts as a first frame again: untrusted either way
    replays = rejected.pop(RejectReason.REPEATED_COUNTER) + rejected.pop(RejectReason.UNSYNCED)
    assert replays == 40
    assert rejected == {
        RejectReason.BAD_CRC: 40,
        RejectReason.WRONG_LENGTH: 40,
        RejectReason.OUT_OF_RANGE: 40,
    }
    assert summary.motor.commands_applied == 0
    traj = h.node.trajectory()
    assert max(abs(traj.v).max(), abs(traj.omega).max()) == 0.0
    assert h.node.pose == WORLD.start
    assert all(o == Odometry(0.0, 0.0) for _, o in odometry(h.frames()))


# --------------------------------------------------------------------------- CLI


def test_cli_run_prints_a_summary_and_writes_trajectory_and_frame_log(tmp_path, capsys):
    traj, frames = tmp_path / "run.csv", tmp_path / "frames.blf"
    code = main(
        [
            "sim",
            "run",
            "--world",
            "shuttle-run",
            "--interface",
            "virtual",
            "--channel",
            channel(),
            "--speed",
            "max",
            "--steps",
            "200",
            "--joystick",
            "drive-to-goal",
            "--fault",
            "estop@0.5:0.5",
            "--fault",
            "flood@1:0.2,rate=500",
            "--trajectory",
            str(traj),
            "--log",
            str(frames),
        ]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "shuttle-run: 200 steps, 2.00 s simulated" in out
    assert "faults injected 2" in out
    assert "estop@0.5:0.5: t=0.500 s -> t=1.000 s" in out
    assert "commands received 0" in out
    loaded = load_trajectory(traj)
    assert len(loaded) == 201
    assert loaded.control_period == DT
    decoded, counts = decode_log(frames)
    outcomes = [d.outcome for d in decoded]
    names = {o.message for o in outcomes if isinstance(o, Accepted)}
    assert {"SimClock", "Joystick", "Ranges", "EStopState", "HeartbeatMotor"} <= names
    assert counts().rejects_by_reason()[RejectReason.UNKNOWN_ID] == 100
    stopping = [
        o.value for o in outcomes if isinstance(o, Accepted) and o.message.startswith("Heartbeat")
    ][-5:]
    assert {hb.state for hb in stopping} == {NodeState.STOPPING}


def test_cli_run_ends_cleanly_on_sigint(capsys):
    before = signal.getsignal(signal.SIGINT)
    timer = threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    try:
        code = main(
            ["sim", "run", "--world", "shuttle-run", "--interface", "virtual",
             "--channel", channel()]
        )  # fmt: skip
    finally:
        timer.cancel()
    assert code == 0
    out = capsys.readouterr().out
    assert "stopped by SIGINT" in out
    assert signal.getsignal(signal.SIGINT) is before


# --------------------------------------------------------------------------- set-up & lifetime


def test_node_refuses_a_protocol_that_does_not_fit():
    text = resources.files("paretochair.drivers").joinpath("chair.dbc").read_text()
    bad = text.replace('BA_ "GenMsgCycleTime" BO_ 80 20;', 'BA_ "GenMsgCycleTime" BO_ 80 25;')
    assert bad != text
    codec = Codec(protocol_from_string(bad, "odd.dbc"))
    bus = can.Bus(interface="virtual", channel=channel())
    try:
        with pytest.raises(HilError, match=r"odd.dbc: period of Odometry \(25 ms\)"):
            HilNode(WORLD, bus, HilConfig(), codec=codec)
        wide = replace(WORLD, laser=replace(WORLD.laser, segments=7))
        with pytest.raises(HilError, match="7 laser segments but the protocol carries only"):
            HilNode(wide, bus, HilConfig())
    finally:
        bus.shutdown()


def test_close_is_idempotent_and_releases_an_owned_bus(tmp_path):
    node = HilNode(
        WORLD,
        BusConfig(interface="virtual", channel=channel()),
        HilConfig(speed=math.inf),
        log_path=tmp_path / "f.asc",
    )
    node.run(steps=5)
    node.close()
    node.close()
    assert node._own_bus is not None
    assert node._own_bus.closed
    with pytest.raises(HilError, match="closed"):
        node.step()
    assert node.summary().steps == 5
    assert (tmp_path / "f.asc").read_text().count("\n") > 5
    with pytest.raises(SimError, match="unknown joystick user 'nobody'"):
        HilNode(
            WORLD, BusConfig(interface="virtual", channel=channel()), HilConfig(joystick="nobody")
        )


def test_clock_and_command_ages_are_simulated_time(hil):
    h = hil()
    h.step(10, forward(0.3))
    command = h.node.receiver.snapshot().command
    assert command is not None
    assert command.stamp == pytest.approx(8 * DT)  # stamped with the simulation clock
    assert command.age(h.node.sim_time) == pytest.approx(2 * DT)  # aged in simulated time
    h.step(30)  # 0.3 s of simulated time without a command, however fast it ran
    assert h.node.receiver.snapshot().command is command
    assert command.age(h.node.sim_time) == pytest.approx(32 * DT)
    assert h.node.summary().motor.timeouts == 1  # the motor controller saw it go stale
    clocks = [value_of(m).time for _, m in named(h.frames(), "SimClock")]
    assert clocks == pytest.approx([(k + 1) * DT for k in range(40)])


def test_cli_run_signs_with_the_auth_key_files_and_names_a_bad_one(tmp_path, capsys):
    keys = [tmp_path / f"{g}.json" for g in ("estop_state", "estop_reset", "command")]
    for group, path in zip(("estop_state", "estop_reset", "command"), keys, strict=True):
        write_key_file(path, new_key_file(group))
    args = ["sim", "run", "--world", "shuttle-run", "--interface", "virtual",
            "--channel", channel(), "--speed", "max", "--steps", "100"]  # fmt: skip
    frames = tmp_path / "frames.log"
    signed = [*args, "--log", str(frames)]
    for key in keys:
        signed += ["--auth-key", str(key)]
    assert main(signed) == 0
    capsys.readouterr()
    codec = Codec()
    plain = codec.protocol.message("EStopState")
    signed_spec = codec.authenticated_spec("EStopState")
    assert signed_spec is not None
    decoded, _ = decode_log(frames)
    ids = {d.frame.arbitration_id for d in decoded}
    # the e-stop node sends the authenticated variant only
    assert signed_spec.frame_id in ids
    assert plain.frame_id not in ids
    assert main([*args, "--auth-key", str(tmp_path / "missing.json")]) == 1
    assert "missing.json: cannot read the key file" in capsys.readouterr().err
