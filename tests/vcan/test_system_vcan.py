"""The whole system on vcan0 as separate processes, authenticated profile on (issue #14).

One candump, one simulated chair, one daemon (killed and restarted once) and one
caregiver for the module; the tests run in file order on one simulated timeline: the
paper's policy-switching run, the frames on the wire, the daemon killed and restarted,
the faults, an attacker, caregiver garbage, a flood, and the soak last. Every time is
simulated time read from the recording (see :mod:`.system`).
"""

from __future__ import annotations

import json
import math
import os
import signal
import statistics
import subprocess
import sys
from collections import Counter
from collections.abc import Iterator
from itertools import pairwise
from typing import Any

import pytest
import zenoh

from paretochair.daemon.commands.demo import shipped_set_path
from paretochair.daemon.config import ModeSettings
from paretochair.drivers.e2e import e2e_crc
from paretochair.policies.setfile import load_set_file

from ..daemon.zenoh_helpers import CHAIR, ROOT, plain_config
from .system import (
    IDS,
    REPORT,
    START,
    Options,
    Process,
    System,
    calibrate,
    need,
    start_system,
)

#: Opt-in (``PARETOCHAIR_VCAN_SYSTEM=1 bash .ci/vcan``): under TCG on the 2-core CI machine
#: its Python processes take 44-95 wall seconds to start, and the daemon process cannot keep
#: its 50 Hz on the simulated clock even at 0.25x real time (44 gaps of more than three
#: command periods in the 2-minute soak, which alone took 13 minutes), so the module does
#: not fit the tier's 20 minutes here (issue #14; KVM hangs at boot here, DESIGN.md §8).
#: The fixture's start-up counts against the first test's time-out: a generous one.
pytestmark = [pytest.mark.system, pytest.mark.timeout(7200)]

PRESETS = {p.name: p.target for p in ModeSettings().presets}
#: The paper's order A -> C -> B (careful, fast, balanced); a change every CHANGE_EVERY s.
PHASES = ("careful", "fast", "balanced")
CHANGE_EVERY = 10.0
#: Seconds after a change before its speed counts (the dwell, the policy's ramp).
SETTLE = 3.0
#: Largest growth of the daemon's resident memory over the soak, KiB.
MEMORY_BOUND_KIB = 16 * 1024
#: The command period (VelocityCommand(Auth)'s cycle time), s.
PERIOD = 0.02
#: Simulated minutes of the soak (``--long``: ten).
SOAK_MINUTES = 2.0


@pytest.fixture(scope="module")
def system(vcan_channel: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    speed = calibrate()
    REPORT.notes.append(f"sim speed (calibrated): {speed:.2f} x real time")
    s = start_system(vcan_channel, tmp_path_factory.mktemp("system"), speed, Options(auth=True))
    try:
        yield s
    finally:
        s.close()


def _target(name: str) -> str:
    return " ".join(f"{k}={v:g}" for k, v in PRESETS[name].items())


def _predicted_laps(policy: int) -> float:
    pset = load_set_file(shipped_set_path()).pset
    column = [o.name for o in pset.objectives].index("laps")
    return float(pset.values[policy, column])


def _policy_in(system: System, t0: float, t1: float) -> set[int]:
    return {int(s["active_policy"]) for _, s in system.status(t0, t1) if s["policy_active"]}


def _ensure_driving(system: System) -> None:
    """Back to autonomous driving (after a stop that left the mode, or a latch)."""
    t = system.now
    if system.driving(system.wait(2.0) - 1.0, math.inf):
        return
    system.to_autonomous()
    system.wait(3.0)
    assert system.driving(system.now - 1.0, math.inf), f"not driving again after {t:.1f} s"


#: What the soak measured, for the switching test that reads the same run.
SOAK: dict[str, Any] = {}


def test_soak_with_a_preference_change_every_few_seconds(system, request):
    """The soak, and the paper's policy-switching run within it: A -> C -> B (careful,
    fast, balanced) over and over, a change every ``CHANGE_EVERY`` simulated seconds."""
    assert system.daemon is not None
    assert system.caregiver is not None
    long = request.config.getoption("--long", default=False) or os.environ.get(
        "PARETOCHAIR_VCAN_LONG"
    )
    minutes = 10.0 if long else SOAK_MINUTES
    SOAK["autonomous"] = system.to_autonomous()
    rss0 = system.daemon.rss_kib()
    first = system.sim_status()
    t0 = first["time"]
    phases: list[tuple[str, float]] = []
    while system.now < t0 + minutes * 60:
        name = PHASES[len(phases) % len(PHASES)]
        phases.append((name, system.now))
        system.caregiver.ask(f"set {_target(name)}")
        system.until(phases[-1][1] + CHANGE_EVERY)
    last = system.sim_status()
    t1 = last["time"]
    rss1 = system.daemon.rss_kib()
    SOAK.update(phases=phases, first=first, last=last, t1=t1)
    # no deadline-miss burst: never three command periods without a command
    commands = [t for t, _, _ in system.commands(t0, t1)]
    gaps = [b - a for a, b in pairwise(commands)]
    bursts = sum(1 for g in gaps if g > 3 * PERIOD + 1e-6)
    misses = sum(1 for g in gaps if g > PERIOD + 1e-6)
    assert bursts == 0
    # memory: bounded
    assert rss1 - rss0 <= MEMORY_BOUND_KIB, (rss0, rss1)
    # every frame accounted for: what the sim sent = on the wire (+ candump's drops); the
    # commands the daemon put on the wire = received + rejected by the motor controller
    counts = _accounting(system, first, last, t0, t1)
    REPORT.frames["soak"] = counts
    missing = counts["sent by the sim"] - counts["on the wire (candump)"]
    assert 0 <= missing <= counts["candump drops"], counts
    assert counts["lost (counter gaps)"] <= counts["candump drops"], counts
    assert abs(counts["commands unaccounted"]) <= 2, counts
    assert last["contact_steps"] == 0
    REPORT.notes.append(
        f"soak: {minutes:g} simulated min, {len(phases)} preference changes, "
        f"{len(commands)} commands, {misses} later than one period, 0 bursts, daemon RSS "
        f"{rss0 / 1024:.1f} -> {rss1 / 1024:.1f} MiB (bound +{MEMORY_BOUND_KIB // 1024} MiB)"
    )


def test_the_papers_policy_switching_run(system):
    """Within the soak: each policy in force after its request, laps without contact,
    median speeds in the order the set predicts, the switch on the daemon's next tick."""
    assert SOAK, "the soak ran first"
    phases, first, last = SOAK["phases"], SOAK["first"], SOAK["last"]
    assert last["contact_steps"] == 0
    assert last["laps"] > first["laps"], "no lap completed"
    ends = [t for _, t in phases[1:]] + [SOAK["t1"]]
    speeds: dict[str, list[float]] = {}
    policies: dict[str, set[int]] = {}
    for (name, t0), t1 in zip(phases, ends, strict=True):
        policies.setdefault(name, set()).update(_policy_in(system, t0 + SETTLE, t1))
        speeds.setdefault(name, []).extend(v for _, v in system.odometry(t0 + SETTLE, t1))
    assert all(len(p) == 1 for p in policies.values()), policies
    chosen = {name: next(iter(p)) for name, p in policies.items()}
    assert len(set(chosen.values())) == len(PHASES)
    medians = {name: statistics.median(v) for name, v in speeds.items()}
    # the order the set predicts: more laps (the objective) is faster driving
    predicted = sorted(PHASES, key=lambda n: _predicted_laps(chosen[n]))
    assert sorted(PHASES, key=lambda n: medians[n]) == predicted, (medians, chosen)
    # the daemon switches on its next tick after the request reached it (its audit log,
    # stamped on the simulated clock, says when it arrived)
    audit = system.audit()
    start = SOAK["autonomous"]
    requests = [r for r in audit if r.event == "preference_request" and (r.t or 0) >= start]
    applied = [r for r in audit if r.event == "preference_applied" and (r.t or 0) >= start]
    assert len(requests) == len(applied) == len(phases)
    for request, done in zip(requests, applied, strict=True):
        delay = float(done.fields["time"]) - (request.t or 0.0)
        assert delay <= PERIOD + 1e-6
        REPORT.reaction("preference request -> applied (daemon tick)", max(delay, 0.0))
    REPORT.notes.append(
        "policy switching (A -> C -> B): "
        + ", ".join(f"{n} policy {chosen[n]} median {medians[n]:.2f} m/s" for n in PHASES)
        + f"; laps {last['laps'] - first['laps']}, contacts 0"
    )


def test_frames_on_the_wire_decode_with_the_dbc_at_the_configured_rate(system):
    t0, t1 = 1.0, system.now
    frames = system.recording.between(t0, t1)
    assert frames
    unknown = [f for f in frames if f.name is None]
    assert not unknown, unknown[:5]
    undecodable = [f for f in frames if f.decode() is None]
    assert not undecodable, undecodable[:5]
    # the command rate: one per period of simulated time, no more, no fewer
    commands = [t for t, _, _ in system.commands(t0, t1)]
    expected = (commands[-1] - commands[0]) / PERIOD + 1
    assert abs(len(commands) - expected) <= 2, (len(commands), expected)
    gaps = [b - a for a, b in pairwise(commands)]
    assert max(gaps) <= 3 * PERIOD + 1e-6
    assert system.recording.drops == 0
    REPORT.notes.append(
        f"wire: {len(frames)} frames decoded by cantools, {len(commands)} commands over "
        f"{t1 - t0:.1f} s simulated ({len(commands) / (t1 - t0):.1f} /s)"
    )


def test_a_killed_daemon_meets_the_motor_timeout_and_a_restart_comes_up_latched(system):
    assert system.daemon is not None
    assert system.driving(system.now - 1.0, math.inf)
    system.daemon.stop(signal.SIGKILL)
    killed_at = system.now
    system.wait(2.0)
    last = max(t for t, _, _ in system.commands(killed_at - 1.0, math.inf))
    after_kill = system.sim_status()
    timeouts = [e for e in after_kill["braking"] if e["cause"] == "timeout"]
    assert timeouts, after_kill["braking"]
    event = timeouts[-1]
    assert event["v_start"] > 0.05  # it was driving
    # the sim's motor controller: 0.2 s without a command, then its ramp, then the brake
    ramp = event["began_at"] - last
    assert ramp <= 0.2 + 0.02
    assert event["standstill_at"] is not None
    odometry = system.odometry(event["began_at"], math.inf)
    assert odometry[0][1] > 0.0
    assert odometry[-1][1] == 0.0
    REPORT.fault("SIGKILL of the daemon")
    REPORT.reaction("daemon killed -> motor ramp-down begins (after the last command)", ramp)
    REPORT.reaction(
        "daemon killed -> standstill (after the last command)", event["standstill_at"] - last
    )
    # the restarted daemon: latched (the e-stop latch of a daemon that died driving)
    system.start_daemon()
    start = system.now
    system.wait(3.0)
    assert not system.driving(start, math.inf)
    reasons = {s["stop_reason"] for _, s in system.status(start + 1.0, math.inf)}
    assert "estop" in {str(r) for r in reasons}, reasons
    # the profile button alone does not free it: the reset on the chair does
    system.sim.ask("profile 1.2")
    system.wait(2.0)
    assert not system.driving(start, math.inf)
    # a new caregiver session for the new daemon (the old one's peer is gone)
    assert system.caregiver is not None
    system.caregiver.stop()
    system.start_caregiver()
    _ensure_driving(system)


def test_silent_ranges_bring_the_command_to_zero_within_500_ms(system):
    _ensure_driving(system)
    start = round(system.now + 1.0, 2)
    system.until(start - 0.5)
    assert system.driving(start - 1.5, start - 0.5)
    spec = f"drop@{start:g}:2,target=Ranges"
    system.fault(spec)
    REPORT.fault(spec)
    system.until(start + 2.5)
    assert not system.recording.between(start + 0.05, start + 2.0, "Ranges")
    zero = system.first_zero_command(start)
    assert zero - start <= 0.5
    REPORT.reaction("ranges silent -> command 0", zero - start)
    _ensure_driving(system)


#: Bad frames from the sim, one after the other (their times: simulated s from the start).
BAD_FRAMES = (
    "corrupt@{t}:0.03,target=Ranges,how=crc",
    "freeze-counter@{t}:0.15,target=Ranges",
    "corrupt@{t}:0.03,target=Joystick,how=length",
)


def test_bad_frames_are_counted_ignored_and_the_chair_stays_safe(system):
    _ensure_driving(system)
    begin = system.now + 1.0
    for k, spec in enumerate(BAD_FRAMES):
        text = spec.format(t=f"{round(begin + 1.5 * k, 2):g}")
        system.fault(text)
        REPORT.fault(text)
    end = begin + 1.5 * len(BAD_FRAMES)
    system.until(end + 0.5)
    bad = [f for f in system.recording.between(begin - 0.01, end) if _damaged(f)]
    assert len(bad) >= 2, "the damaged frames are on the wire"
    # commands at their rate throughout; every one that drives came with a fresh view
    commands = system.commands(begin - 0.5, end)
    assert max(b - a for (a, _, _), (b, _, _) in pairwise(commands)) <= 3 * PERIOD + 1e-6
    _no_stale_driving(system, begin - 0.5, end)
    REPORT.notes.append(f"bad frames: {len(bad)} damaged frames on the wire, none driven on")


def _damaged(frame) -> bool:
    name = frame.name
    if name is None:
        return False
    if frame.decode() is None:
        return True
    if name in ("Ranges", "Joystick") and frame.data:
        return e2e_crc(frame.ident, frame.data, 0) != frame.data[0]
    return False


def _no_stale_driving(system: System, t0: float, t1: float) -> None:
    """No command that drives is sent when the newest valid range frame is older than
    three of its periods (the daemon's stale-input limit)."""
    ranges = [f.t for f in system.recording.between(t0 - 1.0, t1, "Ranges") if not _damaged(f)]
    for t, v, enable in system.commands(t0, t1):
        if enable and v != 0.0:
            newest = max((r for r in ranges if r <= t), default=-math.inf)
            assert t - newest <= 3 * 0.05 + 0.03, f"driving at {t:.2f} s on ranges of {newest:.2f}"


def test_error_frames_stop_the_chair(system):
    _ensure_driving(system)
    start = round(system.now + 1.0, 2)
    spec = f"error-frames@{start:g}:0.3,class=passive"
    system.fault(spec)
    REPORT.fault(spec)
    system.until(start + 1.5)
    assert [f for f in system.recording.between(start - 0.01, start + 0.5) if f.error]
    zero = system.first_zero_command(start)
    assert zero - start <= 0.25
    REPORT.reaction("error frames (passive) -> command 0", zero - start)
    reasons = {str(s["stop_reason"]) for _, s in system.status(start, start + 0.5)}
    assert "bus_fault" in reasons, reasons
    _ensure_driving(system)


def test_an_attacker_cannot_release_reset_or_drive_the_chair(system):
    system.sim.ask("estop press")
    pressed = system.wait(1.0)
    before = system.sim_status()
    attacker = Process(
        "attacker",
        [sys.executable, "-m", "tests.vcan.attacker", "--channel", system.channel,
         "--seconds", str(max(3.0, 2.0 / system.speed)), "--replay"],
        system.directory,
        stdin=False,
    )  # fmt: skip
    system.extra.append(attacker)
    sent = json.loads(attacker.expect(lambda s: s.startswith("{"), START))["sent"]
    attack_end = system.now
    system.sim.ask("estop release")
    system.wait(1.5)
    after = system.sim_status()
    assert sent.get("VelocityCommand", 0) > 10
    assert sent.get("EStopReset", 0) > 10
    assert any("replayed" in k for k in sent), sent
    # the chair never moved, the daemon stayed latched, the motor refused every forgery
    assert not system.driving(pressed, math.inf, v_min=0.005)
    reasons = {str(s["stop_reason"]) for _, s in system.status(pressed + 0.2, math.inf)}
    assert reasons == {"estop"}, reasons
    assert after["commands_received"] - before["commands_received"] > 0  # the daemon's holds
    rejected = sum(after["commands_rejected"].values()) - sum(before["commands_rejected"].values())
    other = after["other_rejected"] - before["other_rejected"]
    assert rejected + other > 0
    REPORT.fault(f"attacker (authenticated profile on): {sent}")
    REPORT.notes.append(
        f"attacker, profile on: sent {sum(sent.values())} forged/replayed frames over "
        f"{attack_end - pressed:.1f} s simulated; motor rejected {rejected + other}; chair still"
    )
    _ensure_driving(system)


def test_caregiver_garbage_is_rejected_and_the_status_says_why(system):
    assert system.caregiver is not None
    before = json.loads(system.caregiver.ask("status"))
    config = plain_config(system.endpoint)
    with zenoh.open(config) as session:
        session.put(f"paretochair/{CHAIR}/preference/mallory", b"not json at all")
        session.put(f"paretochair/{CHAIR}/preference/mallory", b'{"target": {"laps": 7}}')
    deadline = system.now + 5.0
    while True:
        status = json.loads(system.caregiver.ask("status"))
        if status["rejected"] >= before["rejected"] + 2 or system.now > deadline:
            break
        system.wait(0.5)
    assert status["rejected"] >= before["rejected"] + 2
    assert status["last_rejected"] is not None
    assert "mallory" in status["last_rejected"]["key"]
    assert status["last_rejected"]["reason"], status["last_rejected"]
    REPORT.fault("caregiver garbage (2 payloads)")


def test_a_flood_never_lets_the_chair_drive_on_stale_data(system):
    need("cangen")
    _ensure_driving(system)
    start = system.now
    flood = subprocess.Popen(
        ["cangen", system.channel, "-g", "0.25", "-I", "0", "-L", "8", "-D", "r", "-i"],
        cwd=ROOT,
    )
    try:
        system.wait(3.0)
    finally:
        flood.terminate()
        flood.wait(30)
    end = system.now
    system.wait(1.0)
    junk = [f for f in system.recording.between(start, end) if f.ident == 0 and not f.error]
    rate = len(junk) / (end - start)
    REPORT.fault(f"flood: cangen -g 0.25 (id 0x000), {len(junk)} frames")
    REPORT.notes.append(
        f"flood: {rate:.0f} junk frames per simulated s, candump drops {system.recording.drops}"
    )
    assert junk
    # commands at their rate, or a named stop
    commands = system.commands(start, end)
    statuses = system.status(start, end)
    for (a, _, _), (b, _, _) in pairwise(commands):
        if b - a > 3 * PERIOD + 1e-6:
            named = {str(s["stop_reason"]) for t, s in statuses if a <= t <= b + 0.2}
            assert named - {"none"}, f"command gap {a:.2f}-{b:.2f} s without a named stop"
    _no_stale_driving(system, start, end)


def _accounting(system: System, first, last, t0: float, t1: float) -> Counter[str]:
    """Frame accounting over [t0, t1) from the sim's counters and the recording."""
    counts: Counter[str] = Counter()
    eps = 1e-7
    for name in (n for n in last["frames_sent"] if n in IDS):
        sent = last["frames_sent"][name] - first["frames_sent"].get(name, 0)
        if name == "SimClock":  # a clock frame stamps itself: those of (t0, t1]
            frames = system.recording.between(t0 + eps, t1 + eps, name)
        else:  # the others: sent after SimClock(t0), before SimClock(t1)
            frames = system.recording.between(t0 - eps, t1 - eps, name)
        counts["sent by the sim"] += sent
        counts["on the wire (candump)"] += len(frames)
        if "Auth" not in name:  # the authenticated frames carry a freshness value instead
            counts["lost (counter gaps)"] += _counter_gaps(frames)
    wire = system.commands(t0, t1)
    received = last["commands_received"] - first["commands_received"]
    rejected = sum(last["commands_rejected"].values()) - sum(first["commands_rejected"].values())
    counts["commands on the wire"] = len(wire)
    counts["commands received by the motor"] = received
    counts["commands rejected by the motor"] = rejected
    counts["commands unaccounted"] = len(wire) - received - rejected
    counts["candump drops"] = system.recording.drops
    return counts


def _counter_gaps(frames) -> int:
    gaps = 0
    previous = None
    for frame in frames:
        if len(frame.data) < 2:
            continue
        counter = frame.data[1] & 0x0F
        if previous is not None:
            gaps += (counter - previous - 1) % 15
        previous = counter
    return gaps
