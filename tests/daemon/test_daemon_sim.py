"""The daemon driving the simulated chair over the virtual bus, in simulated time."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from paretochair.daemon.config import ModeSettings
from paretochair.daemon.reasons import Stop
from paretochair.drivers.messages import Mode
from paretochair.sim.faults import DropFrames

from .rig import close, holds_for, rig


class Stick:
    """A joystick user holding a fixed deflection (R-Net units)."""

    name = "stick"

    def __init__(self, x: float, y: float) -> None:
        self.x, self.y = x, y

    def reset(self) -> None:
        """Nothing to forget."""

    def deflect(self, view: object) -> tuple[float, float]:
        return self.x, self.y


def push(r, t, x, y):
    r.at(t, lambda: setattr(r.node, "user", Stick(x, y)))


@pytest.fixture
def started(tmp_path):
    r = rig(tmp_path)
    yield r
    close(r)


@pytest.mark.safety("SR-START-01", "SR-LATCH-02")
def test_the_chair_drives_only_after_the_reset_and_then_follows_the_stick(started):
    r = started
    push(r, 1.5, 0, 60)
    r.run(4.0)
    before = r.decisions(0.0, 0.55)
    assert all(not d.decision.command.drive_enable for d in before)
    assert Stop.ESTOP_LATCHED in before[-1].decision.stops
    assert r.first(lambda d: not d.decision.latched) is not None
    v = r.trajectory().v
    assert v.max() > 0.3  # it drove
    assert r.decisions(3.5, 4.0)[-1].decision.mode is Mode.MANUAL


@pytest.mark.safety("SR-STALE-01")
def test_stale_ranges_stop_the_chair_within_three_periods(started):
    r = started
    push(r, 1.5, 0, 60)
    r.at(4.0, lambda: r.node.inject(DropFrames(start=4.0, duration=1.0, target="Ranges")))
    r.run(6.5)
    last_frame = 4.0 - 0.05  # ranges are sent every 50 ms; the last before the drop
    hold = r.first(lambda d: holds_for(d, Stop.STALE_INPUT), 3.9)
    assert hold is not None
    assert hold - last_frame <= 3 * 0.05 + 0.01 + 0.02 + 1e-9
    assert "stale_ranges" in r.decisions(hold, hold + 0.02)[0].decision.faults
    # the chair came to a standstill within 0.5 s of the last trusted range frame
    traj = r.trajectory()
    after = traj.v[(traj.t >= last_frame + 0.5) & (traj.t < 5.0)]
    assert np.all(np.abs(after) < 1e-6)


@pytest.mark.safety("SR-STALE-01")
def test_one_lost_range_frame_does_not_stop_the_chair(started):
    r = started
    push(r, 1.5, 0, 60)
    r.at(4.0, lambda: r.node.inject(DropFrames(start=4.0, duration=0.05, target="Ranges")))
    r.run(5.0)
    assert not any(Stop.STALE_INPUT in d.decision.stops for d in r.decisions(3.5, 5.0))


@pytest.mark.safety("SR-ESTOP-01", "SR-LATCH-01", "SR-LATCH-02", "SR-RESUME-01")
def test_the_estop_stops_latches_and_only_the_reset_on_the_chair_frees_it(started):
    r = started
    push(r, 1.5, 0, 60)
    r.at(3.0, r.node.press_estop)
    r.at(4.0, r.node.release_estop)
    r.at(5.5, lambda: r.node.hold_estop_reset(0.3))  # stick still forward: does not count
    push(r, 5.9, 0, 0)
    r.at(6.0, lambda: r.node.hold_estop_reset(0.3))
    push(r, 7.0, 0, 60)
    r.run(8.5)
    pressed = r.first(lambda d: Stop.ESTOP_PRESSED in d.decision.stops, 2.9)
    assert pressed is not None
    assert pressed - 3.0 <= 0.03
    latched = r.decisions(4.2, 6.0)
    assert latched
    assert all(holds_for(d, Stop.ESTOP_LATCHED) for d in latched)
    cleared = r.first(lambda d: not d.decision.latched, 4.2)
    assert cleared is not None
    assert 6.3 <= cleared <= 6.5
    assert all(d.decision.command.v == 0.0 for d in r.decisions(cleared, 7.0))
    assert max(d.decision.command.v for d in r.decisions(7.0, 8.5)) > 0.2
    assert r.daemon.latch.path.exists()


@pytest.mark.safety("SR-CHARGE-01")
def test_charging_inhibits_driving(started):
    r = started
    push(r, 1.5, 0, 60)
    r.at(3.0, lambda: r.node.set_charging(True))
    r.run(5.0)
    charging = r.first(lambda d: holds_for(d, Stop.CHARGING), 3.0)
    assert charging is not None
    assert charging - 3.0 <= 1.1
    assert all(holds_for(d, Stop.CHARGING) for d in r.decisions(charging, 5.0))


@pytest.mark.safety("SR-BATT-01")
def test_a_low_battery_halves_the_speed(tmp_path):
    from paretochair.sim.motor import BatteryModel  # noqa: PLC0415

    r = rig(tmp_path, hil={"battery": BatteryModel(initial=15.0)})
    try:
        push(r, 1.5, 0, 100)
        r.run(5.0)
        ticks = r.decisions(4.0, 5.0)
        assert max(d.decision.command.v for d in ticks) <= 0.3 + 1e-9
        assert "battery_low" in ticks[-1].decision.faults
    finally:
        close(r)


@pytest.mark.safety("SR-NOSET-01")
def test_without_a_set_the_chair_drives_in_manual_with_the_fault(tmp_path):
    r = rig(tmp_path, with_set=False)
    try:
        push(r, 1.5, 0, 60)
        r.run(3.5)
        d = r.decisions(3.0, 3.5)[-1].decision
        assert d.mode is Mode.MANUAL
        assert d.command.v > 0.1
        assert "no_policy" in d.faults
        assert d.policy is None
    finally:
        close(r)


@pytest.mark.safety("SR-NOSET-01", "SR-SET-01")
def test_a_broken_set_file_leaves_manual_with_the_reason(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "paretochair-set", "version": 1')
    r = rig(tmp_path / "cfg", pareto_set=str(bad))
    try:
        push(r, 1.5, 0, 60)
        r.run(3.0)
        d = r.decisions(2.5, 3.0)[-1].decision
        assert {"no_policy", "set_refused"} <= set(d.faults)
        assert d.command.v > 0.1
        assert "bad.json" in (r.daemon.controller.set_fault or "")
    finally:
        close(r)


def wall_world(tmp_path, heading_deg):
    """A chair 3 m from a long wall, heading at it at ``heading_deg`` off the normal."""
    import math  # noqa: PLC0415

    from .rig import box, world_file  # noqa: PLC0415

    theta = math.radians(heading_deg)
    return world_file(
        tmp_path / "worlds",
        f"wall{int(heading_deg)}",
        [
            box(5.1, 0.0, 0.2, 20.0),
            box(-5.0, 0.0, 0.2, 20.0),
            box(0, 9.9, 10.0, 0.2),
            box(0, -9.9, 10.0, 0.2),
        ],
        start=(2.0, 0.0, theta),
    )


@pytest.mark.safety("SR-ZONE-01", "SR-ZONE-02", "SR-STALE-01")
@pytest.mark.parametrize("heading", [0.0, 45.0, -45.0])
def test_full_speed_at_a_wall_stops_short_of_it_even_with_a_range_frame_lost(tmp_path, heading):
    from paretochair.sim.faults import DropFrames as Drop  # noqa: PLC0415

    r = rig(tmp_path, wall_world(tmp_path, heading), with_set=False)
    try:
        push(r, 1.5, 0, 100)
        r.at(4.0, lambda: r.node.inject(Drop(start=4.0, duration=0.05, target="Ranges")))
        r.run(14.0)
        traj = r.trajectory()
        assert traj.v.max() > 0.55  # it did reach full speed
        assert r.contacts() == 0
        assert abs(traj.v[-1]) < 1e-6  # and stands before the wall
        gap = 5.0 - traj.x[-1] - 0.3  # wall face at x = 5.0; chair radius 0.3
        assert 0.0 < gap < 0.4
    finally:
        close(r)


@pytest.mark.safety("SR-ZONE-02")
def test_a_post_at_the_edge_of_a_segment_window_is_seen_in_time(tmp_path):
    from .rig import box, world_file  # noqa: PLC0415

    # a thin post 0.27 m to the left of the path: it grazes the chair's side, and from
    # 0.8 m on it stands near the 18-degree edge between the centre and the left segment
    world = world_file(
        tmp_path / "worlds",
        "post",
        [box(3.0, 0.27, 0.06, 0.06), box(9.0, 0.0, 0.2, 8.0), box(-2.0, 0.0, 0.2, 8.0)],
        start=(0.0, 0.0, 0.0),
    )
    r = rig(tmp_path, world, with_set=False)
    try:
        push(r, 1.5, 0, 100)
        r.run(12.0)
        traj = r.trajectory()
        assert traj.v.max() > 0.55
        assert r.contacts() == 0
        assert traj.x[-1] < 3.0  # it stopped before passing the post
    finally:
        close(r)


@pytest.mark.safety("SR-ZONE-01", "SR-BLIND-01")
def test_a_user_driving_to_the_goal_gets_through_the_narrow_corridor_mostly_moving(tmp_path):
    r = rig(tmp_path, "narrow-corridor", joystick="drive-to-goal", with_set=False)
    try:
        r.run(80.0)
        traj = r.trajectory()
        assert traj.laps >= 1, "the chair did not get through the corridor to the goal"
        reached = float(traj.t[np.argmax(traj.lap >= 1)])
        assert r.contacts() == 0
        assert r.stopped_share(2.0, reached) <= 0.05
    finally:
        close(r)


@pytest.mark.safety("SR-RETRACE-01", "SR-BLIND-01")
def test_a_chair_parked_against_a_wall_backs_out_through_the_retrace_buffer(tmp_path):
    r = rig(tmp_path, wall_world(tmp_path, 0.0), with_set=False)
    try:
        push(r, 1.5, 0, 100)
        push(r, 12.0, 0, 0)
        push(r, 13.0, 0, -100)
        r.run(22.0)
        traj = r.trajectory()
        parked = traj.x[traj.t <= 12.0][-1]
        assert 5.0 - parked - 0.3 < 0.4  # it had driven up to the wall
        back = traj.v[traj.t > 13.0]
        assert back.min() < -0.25  # faster than the blind cap: the path it came by is known
        # having backed out the whole buffer, it is blind again: slow
        assert back[-1] == pytest.approx(-0.15, abs=0.02)
        assert r.contacts() == 0
    finally:
        close(r)


@pytest.mark.safety("SR-BLIND-01")
def test_reversing_where_the_chair_has_not_been_is_blind_and_slow(tmp_path):
    r = rig(tmp_path, wall_world(tmp_path, 0.0), with_set=False)
    try:
        push(r, 1.5, 0, -100)
        r.run(8.0)
        back = r.trajectory().v
        assert back.min() == pytest.approx(-0.15, abs=0.01)
    finally:
        close(r)


def autonomous(r):
    """At the chair: hold the profile button twice (manual -> shared -> autonomous)."""
    r.at(1.0, lambda: r.node.press_profile(1.2))
    r.at(2.6, lambda: r.node.press_profile(1.2))


def prefer(r, t, target, rid):
    from paretochair.daemon.contract import PreferencePayload  # noqa: PLC0415

    payload = PreferencePayload(target=target, request_id=rid)

    def send():
        outcome = r.daemon.port.request_preference("test", payload, "test")
        assert outcome.accepted, outcome.reason

    r.at(t, send)


#: The config's presets (careful, fast, balanced), and the frugal end of the front.
PRESET = {
    **{p.name: p.target for p in ModeSettings().presets},
    "frugal": {"laps": 0.0, "power_per_lap": 1.0},
}


@pytest.mark.slow
@pytest.mark.safety("SR-AUTO-01", "SR-ZONE-01", "SR-DWELL-01")
def test_every_ordered_pair_of_presets_hands_over_without_contact(tmp_path):
    r = rig(tmp_path, enable=True)
    try:
        autonomous(r)
        order = ["careful", "fast", "balanced", "careful", "balanced", "fast", "careful"]
        phase = 20.0
        for i, name in enumerate(order):
            prefer(r, 5.0 + i * phase, PRESET[name], f"{i}-{name}")
        r.run(5.0 + len(order) * phase)
        assert r.decisions(4.0, 5.0)[-1].decision.mode is Mode.AUTONOMOUS
        policies = [
            r.decisions(5.0 + i * phase + 3.0, 5.0 + (i + 1) * phase)[-1].decision.policy
            for i in range(len(order))
        ]
        assert len(set(policies)) == 3
        assert r.contacts() == 0
    finally:
        close(r)


@pytest.mark.slow
@pytest.mark.safety("SR-AUTO-01", "SR-ZONE-01")
@pytest.mark.parametrize(("first", "then"), [("frugal", "balanced"), ("fast", "careful")])
def test_the_hand_overs_that_touched_without_the_envelope_are_contact_free(tmp_path, first, then):
    r = rig(tmp_path, enable=True)
    try:
        autonomous(r)
        prefer(r, 4.5, PRESET[first], "first")
        prefer(r, 60.0, PRESET[then], "then")
        r.run(90.0)
        assert r.contacts() == 0
    finally:
        close(r)


@pytest.mark.safety("SR-DWELL-01")
def test_a_preference_takes_effect_at_the_first_policy_step_after_the_dwell(tmp_path):
    r = rig(tmp_path, enable=True)
    try:
        autonomous(r)
        prefer(r, 5.0, PRESET["fast"], "a")
        prefer(r, 5.5, PRESET["careful"], "b")
        r.run(9.0)
        switches = [d.decision.now for d in r.decisions(4.0, 9.0) if d.decision.switched]
        assert len(switches) == 2
        first, second = switches
        assert first - 5.0 <= 0.05 + 0.02  # the first policy step after the request
        assert second - first == pytest.approx(2.0, abs=0.05 + 0.02)  # policy_dwell
        steps = [d.decision.now for d in r.decisions(4.0, 9.0) if d.decision.policy_stepped]
        assert second in steps
    finally:
        close(r)


FAULTS = {
    "drop-estop": ("drop@4:1,target=EStopState", Stop.ESTOP_MISSING),
    "corrupt-joystick-crc": ("corrupt@4:1,target=Joystick,how=crc", Stop.STALE_INPUT),
    "corrupt-ranges-length": ("corrupt@4:1,target=Ranges,how=length", Stop.STALE_INPUT),
    "corrupt-odometry-range": ("corrupt@4:1,target=Odometry,how=range", Stop.STALE_INPUT),
    "freeze-counter-ranges": ("freeze-counter@4:1,target=Ranges", Stop.STALE_INPUT),
    "stuck-joystick-mismatch": ("stuck-joystick@4:1,how=mismatch", Stop.STALE_INPUT),
    "error-frames-passive": ("error-frames@4:1,class=passive", Stop.BUS_FAULT),
    "error-frames-bus-off": ("error-frames@4:1,class=bus-off", Stop.BUS_FAULT),
    "invalid-ranges": ("invalid-ranges@4:1,segments=2", Stop.OBSTACLE),
    "estop-fault": ("estop@4:1,state=fault", Stop.ESTOP_PRESSED),
}


@pytest.mark.safety("SR-STALE-01", "SR-ESTOP-01", "SR-BUS-01", "SR-ZONE-04", "SR-LATCH-01")
@pytest.mark.parametrize("name", sorted(FAULTS))
def test_every_fault_the_simulated_chair_injects_stops_it_with_its_reason(tmp_path, name):
    from paretochair.sim.faults import parse_fault  # noqa: PLC0415

    spec, reason = FAULTS[name]
    r = rig(tmp_path)
    try:
        push(r, 1.5, 0, 60)
        r.at(3.9, lambda: r.node.inject(parse_fault(spec)))
        r.run(5.5)
        assert r.decisions(3.0, 4.0)[-1].decision.command.v > 0.1  # driving before
        hit = r.first(lambda d: reason in d.decision.stops, 4.0)
        assert hit is not None, f"{spec}: no {reason}"
        assert hit - 4.0 <= 0.25
        # and the chair comes to a standstill within 0.5 s of the fault
        traj = r.trajectory()
        assert np.abs(traj.v[(traj.t > 4.5) & (traj.t < 5.0)]).max() < 1e-6
        assert r.contacts() == 0
    finally:
        close(r)


def test_an_error_warning_or_a_flood_does_not_stop_the_chair(tmp_path):
    from paretochair.sim.faults import parse_fault  # noqa: PLC0415

    r = rig(tmp_path)
    try:
        push(r, 1.5, 0, 60)
        r.at(3.9, lambda: r.node.inject(parse_fault("error-frames@4:1,class=warning")))
        r.at(3.9, lambda: r.node.inject(parse_fault("flood@4:1,rate=1000,id=0x7F0")))
        r.run(5.5)
        ticks = r.decisions(4.0, 5.0)
        assert all(d.decision.command.drive_enable for d in ticks)
        assert any("bus_error_warning" in d.decision.faults for d in ticks)
    finally:
        close(r)


@pytest.mark.safety("SR-STALE-01", "SR-AUTO-01")
@pytest.mark.parametrize("mode", ["manual", "shared", "autonomous"])
@pytest.mark.parametrize("target", ["Ranges", "Joystick"])
def test_a_silent_sensor_stops_the_chair_in_every_mode(tmp_path, mode, target):
    r = rig(tmp_path, enable=True)
    try:
        presses = {"manual": (), "shared": (1.0,), "autonomous": (1.0, 2.6)}[mode]
        for at in presses:
            r.at(at, lambda: r.node.press_profile(1.2))
        push(r, 4.2, 0, 0 if mode == "autonomous" else 60)
        r.at(6.0, lambda: r.node.inject(DropFrames(start=6.0, duration=1.0, target=target)))
        r.run(7.0)
        assert r.decisions(5.5, 6.0)[-1].decision.mode.value == mode
        assert r.decisions(5.5, 6.0)[-1].decision.command.v > 0.05  # it was driving
        period = 0.05 if target == "Ranges" else 0.01
        hold = r.first(lambda d: holds_for(d, Stop.STALE_INPUT), 6.0)
        assert hold is not None
        assert hold - (6.0 - period) <= 3 * period + 0.01 + 0.02 + 1e-9
    finally:
        close(r)


@pytest.mark.safety("SR-BUS-01", "SR-LATCH-01", "SR-LATCH-02")
def test_a_bus_off_holds_until_the_reset_on_the_chair(tmp_path):
    from paretochair.sim.faults import parse_fault  # noqa: PLC0415

    r = rig(tmp_path)
    try:
        push(r, 1.5, 0, 60)
        r.at(3.9, lambda: r.node.inject(parse_fault("error-frames@4:0.3,class=bus-off")))
        push(r, 5.0, 0, 0)
        r.at(6.0, lambda: r.node.hold_estop_reset(0.3))
        push(r, 7.5, 0, 60)
        r.run(9.0)
        held = r.decisions(4.5, 6.0)
        assert held
        assert all(holds_for(d, Stop.BUS_FAULT) for d in held)  # the controller recovered
        assert all(d.decision.latched for d in held)
        assert r.decisions(8.5, 9.0)[-1].decision.command.v > 0.1  # the reset freed it
    finally:
        close(r)


#: A deployable set of an earlier formulation (stopping rule on the hold deceleration only)
#: whose balanced policy crept beside the pillar and, once, into its corner (issue #9 E1).
DEPLOYABLE_SET = Path(__file__).parent / "sets" / "creeps-beside-the-pillar.json"
#: The shuttle-run course (``sim/worlds/shuttle-run.yaml``) as boxes.
SHUTTLE_RUN = [
    (6.0, -0.1, 12.4, 0.2),
    (6.0, 3.1, 12.4, 0.2),
    (-0.1, 1.5, 0.2, 3.0),
    (12.1, 1.5, 0.2, 3.0),
    (4.0, 0.55, 0.8, 1.1),
    (6.0, 1.5, 0.4, 0.4),
    (8.0, 2.45, 0.8, 1.1),
]


@pytest.mark.slow
@pytest.mark.safety("SR-ZONE-06", "SR-ZONE-01")
def test_a_policy_creeping_beside_a_pillar_never_touches_its_unseen_corner(tmp_path):
    # issue #9 E1: the deployable set's balanced policy, started where the demo found it,
    # beside the pillar with its corner just out of view (between the axle and the laser).
    # The zones hold and release it tick after tick while it creeps; the side memory used
    # to forget the corner after 30 s of that and let the chair creep into it (first
    # contact at 103 s). What is beside the chair is forgotten by path driven only.
    from .rig import box, world_file  # noqa: PLC0415

    world = world_file(
        tmp_path / "worlds",
        "pillar-corner",
        [box(*b) for b in SHUTTLE_RUN],
        start=(5.52, 1.86, 22.0),
        goal=(11.0, 1.5),
    )
    balanced = {"laps": 0.5, "power_per_lap": 0.5}
    r = rig(
        tmp_path,
        world,
        enable=True,
        pareto_set=str(DEPLOYABLE_SET),
        modes={"presets": [{"name": "balanced", "target": balanced}]},
    )
    try:
        autonomous(r)
        prefer(r, 4.5, balanced, "balanced")
        r.run(125.0)
        assert r.decisions(120.0, 125.0)[-1].decision.mode is Mode.AUTONOMOUS
        assert r.stopped_share(10.0, 120.0) > 0.3  # it was held and released, creeping
        assert r.contacts() == 0
    finally:
        close(r)
