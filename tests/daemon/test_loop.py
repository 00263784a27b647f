"""The control loop around the tick: failures, a frozen loop, stopping, the recorder."""

from __future__ import annotations

import threading
import time

import pytest

from paretochair.daemon.cli import main
from paretochair.daemon.loop import STOP_CLOCK_WAIT
from paretochair.daemon.reasons import Stop
from paretochair.daemon.recorder import read_recording
from paretochair.daemon.simulation import GATE_TIMEOUT
from paretochair.drivers.messages import Mode

from .rig import close, rig
from .test_daemon_sim import push


@pytest.mark.safety("SR-LOOP-01")
def test_a_tick_that_raises_sends_a_hold_and_the_loop_goes_on(tmp_path):
    r = rig(tmp_path)
    try:
        push(r, 1.5, 0, 60)
        real = r.daemon.controller.tick
        calls = {"n": 0}

        def flaky(inp):
            calls["n"] += 1
            if 3.0 <= inp.now < 3.1:
                raise RuntimeError("injected")
            return real(inp)

        r.daemon.controller.tick = flaky  # type: ignore[method-assign]
        r.run(4.0)
        bad = r.decisions(3.0, 3.1)
        assert bad
        assert all(Stop.INTERNAL_FAULT in d.decision.stops for d in bad)
        assert all(not d.decision.command.drive_enable for d in bad)
        assert r.daemon.loop.internal_errors == len(bad)
        assert r.decisions(3.5, 4.0)[-1].decision.command.v > 0.0  # and drives again
    finally:
        close(r)


@pytest.mark.safety("SR-LOOP-01")
def test_a_frozen_loop_sends_nothing_and_the_motor_brakes_by_itself(tmp_path):
    r = rig(tmp_path)
    frozen = threading.Event()
    try:
        push(r, 1.5, 0, 100)

        def freeze(report):
            if report.decision.now >= 5.0 and not frozen.is_set():
                frozen.set()
                # the loop hangs; once the gate gives up on it the simulator goes on alone
                time.sleep(GATE_TIMEOUT + 3.0)

        r.daemon.loop.observe(freeze)
        r.run(8.0)
        summary = r.node.summary()
        assert summary.motor.timeouts >= 1
        event = next(e for e in summary.motor.events if e.cause.value == "timeout")
        assert event.began_at - 5.0 <= 0.2 + 0.02
        traj = r.trajectory()
        assert traj.v[(traj.t > 5.0 + 0.2 + 0.4) & (traj.t < 6.5)].max() < 1e-6
    finally:
        close(r)


@pytest.mark.safety("SR-SHUTDOWN-01")
def test_stopping_holds_until_standstill_then_sends_three_holds_in_standby(tmp_path):
    r = rig(tmp_path)
    try:
        push(r, 1.5, 0, 100)
        r.run(5.0)
        moving = r.trajectory().v[-1]
        assert moving > 0.3
        r.daemon.request_stop()
        assert r.daemon.loop.done.wait(30)
        after = [d for d in r.reports if d.inputs.shutdown]
        assert after
        assert all(Stop.SHUTDOWN in d.decision.stops for d in after)
        assert all(not d.decision.command.drive_enable for d in after)
        assert abs(r.daemon.controller.envelope.measured[0]) < 0.01
        command = r.node.receiver.snapshot().command
        assert command is not None
        assert command.value.mode is Mode.STANDBY
        assert not command.value.drive_enable
    finally:
        close(r)


@pytest.mark.safety("SR-SHUTDOWN-01")
def test_stopping_ends_with_its_holds_when_the_simulated_clock_has_died(tmp_path):
    # --sim-clock: the simulator is the time master; once it is gone no tick falls due,
    # and before the fix the stop sequence waited for one for ever (the daemon hung)
    r = rig(tmp_path)
    try:
        push(r, 1.5, 0, 100)
        r.run(3.0)
        r.chair.stop()  # the simulated chair dies: no more clock frames
        ticks = r.daemon.loop.ticks
        r.daemon.request_stop()
        assert r.daemon.loop.done.wait(4 * STOP_CLOCK_WAIT + 5.0)
        after = [d for d in r.reports if d.inputs.shutdown]
        assert r.daemon.loop.ticks == ticks + len(after) >= ticks + 1
        assert all(not d.decision.command.drive_enable for d in after)
        assert all(Stop.SHUTDOWN in d.decision.stops for d in after)
    finally:
        close(r)


def test_a_daemon_started_with_the_simulator_misses_no_deadline_at_start(tmp_path):
    r = rig(tmp_path)
    try:
        r.run(2.0)
        assert r.reports
        assert r.reports[0].lateness <= 1e-9
        assert r.daemon.loop.deadline_misses == 0
        assert r.daemon.ticker.skipped == 0
    finally:
        close(r)


@pytest.mark.safety("SR-RECORD-01")
def test_a_recorded_run_replays_bit_for_bit(tmp_path, capsys):
    r = rig(tmp_path, recorder={"enabled": True}, enable=True)
    try:
        push(r, 1.5, 0, 60)
        r.at(3.0, r.node.press_estop)
        r.at(3.5, r.node.release_estop)
        push(r, 3.6, 0, 0)
        r.at(4.0, lambda: r.node.hold_estop_reset(0.3))
        push(r, 5.0, -40, 60)
        r.run(7.0)
    finally:
        close(r)
    path = tmp_path / "state" / "ticks.pcrec"
    recording = read_recording(path)
    assert len(recording.ticks) > 300
    assert not recording.truncated
    assert main(["replay-ticks", str(path)]) == 0
    assert "reproduced bit for bit" in capsys.readouterr().out


def test_a_recording_cut_short_loses_only_its_last_record(tmp_path, capsys):
    r = rig(tmp_path, recorder={"enabled": True})
    try:
        push(r, 1.5, 0, 60)
        r.run(3.0)
    finally:
        close(r)
    path = tmp_path / "state" / "ticks.pcrec"
    whole = path.read_bytes()
    n = len(read_recording(path).ticks)
    path.write_bytes(whole[:-7])
    cut = read_recording(path)
    assert cut.truncated
    assert len(cut.ticks) == n - 1
    assert main(["replay-ticks", str(path)]) == 0
    assert "cut short" in capsys.readouterr().out


def test_a_file_that_is_not_a_recording_is_refused_naming_it(tmp_path, capsys):
    bad = tmp_path / "x.pcrec"
    bad.write_bytes(b"hello")
    assert main(["replay-ticks", str(bad)]) == 1
    assert "x.pcrec: not a paretochair tick recording" in capsys.readouterr().err


def test_a_changed_decision_is_reported(tmp_path, capsys):
    from paretochair.daemon import recorder as rec  # noqa: PLC0415

    r = rig(tmp_path, recorder={"enabled": True})
    try:
        push(r, 1.5, 0, 60)
        r.run(2.5)
    finally:
        close(r)
    path = tmp_path / "state" / "ticks.pcrec"
    recording = rec.read_recording(path)
    # rewrite the file with one decision altered
    inputs, decision = recording.ticks[-10]
    from dataclasses import replace  # noqa: PLC0415

    from paretochair.drivers.messages import VelocityCommand  # noqa: PLC0415

    altered = replace(decision, command=VelocityCommand(0.123, 0.0, decision.command.mode, True))
    ticks = list(recording.ticks)
    ticks[-10] = (inputs, altered)
    with rec.TickRecorder(path, recording.header, 10**9) as out:
        from paretochair.daemon.loop import TickReport  # noqa: PLC0415

        for i, (inp, dec) in enumerate(ticks):
            out.record(TickReport(inp, dec, None, 0.0, i + 1, 0, 0))
    assert main(["replay-ticks", str(path)]) == 1
    text = capsys.readouterr().out
    assert "1 of" in text
    assert "command: recorded" in text
