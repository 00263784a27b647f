"""The safety envelope on synthetic inputs: every rule of DESIGN.md §6 / issue E1 item 4."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from paretochair.daemon.envelope import Motion, SafetyEnvelope, Source
from paretochair.daemon.reasons import Stop

from .ticks import FREE, config, tick, timing

DT = 0.02


def envelope(**over):
    cfg = config(**over)
    return SafetyEnvelope(cfg, timing(cfg))


def drive(env, motion, n, start=0.0, **inputs):
    """Apply ``motion`` for ``n`` ticks, feeding the commands back as odometry."""
    out = []
    v = w = 0.0
    for k in range(n):
        t = start + k * DT
        result = env.apply(tick(t, odometry=(v, w), **inputs), motion, frozenset())
        out.append(result)
        v, w = result.v, result.omega
    return out


@pytest.mark.safety("SR-CAP-01")
def test_speed_reverse_and_turn_caps():
    env = envelope()
    res = drive(env, Motion(5.0, 5.0, Source.JOYSTICK), 200)[-1]
    assert res.v == pytest.approx(0.6)
    assert res.omega <= math.radians(45) + 1e-9
    env = envelope()
    # reversing straight into unseen space: blind, so at the blind cap
    res = drive(env, Motion(-5.0, 0.0, Source.JOYSTICK), 200)[-1]
    assert res.v == pytest.approx(-0.15)


@pytest.mark.safety("SR-BLIND-01")
def test_policies_never_reverse():
    env = envelope()
    for source in (Source.POLICY, Source.SHARED):
        res = drive(env, Motion(-0.3, 0.0, source), 50)[-1]
        assert res.v == 0.0


@pytest.mark.safety("SR-ACCEL-01")
def test_acceleration_and_jerk_are_limited_and_the_target_is_not_overshot():
    cfg = config()
    env = SafetyEnvelope(cfg, timing(cfg))
    results = drive(env, Motion(0.6, 0.5, Source.JOYSTICK), 150)
    v = [0.0] + [r.v for r in results]
    a = [(b - c) / DT for b, c in zip(v[1:], v[:-1], strict=True)]
    assert max(abs(x) for x in a) <= cfg.envelope.accel + 1e-9
    jerks = [abs(b - c) / DT for b, c in zip(a[1:], a[:-1], strict=True)]
    # the one step that lands on the target may change the acceleration by a little more
    # than one jerk step (discrete braking curve); every other step keeps the limit
    assert sorted(jerks)[-2] <= cfg.envelope.jerk + 1e-6
    assert max(jerks) <= 1.2 * cfg.envelope.jerk
    assert max(v) <= 0.6 + 1e-12
    assert v[-1] == pytest.approx(0.6)
    w = [0.0] + [r.omega for r in results]
    alpha = [(b - c) / DT for b, c in zip(w[1:], w[:-1], strict=True)]
    assert max(abs(x) for x in alpha) <= cfg.envelope.alpha + 1e-9


@pytest.mark.safety("SR-TIP-01")
def test_tipping_limits_the_turn_rate():
    env = envelope(tip_max=0.2, omega_max_deg=60.0)
    res = drive(env, Motion(0.6, 1.0, Source.JOYSTICK), 200)[-1]
    assert abs(res.v * res.omega) <= 0.2 + 1e-6
    assert res.limited_by == "tipping"


@pytest.mark.safety("SR-STALE-01")
@pytest.mark.parametrize(
    ("stale", "fault"),
    [
        ({"joystick_age": 0.041}, "stale_joystick"),
        ({"range_age": 0.161}, "stale_ranges"),
        ({"odometry_age": 0.071}, "stale_odometry"),
        ({"joystick": None}, "stale_joystick"),
        ({"ranges": (FREE, FREE, None, FREE, FREE)}, "stale_ranges"),
    ],
)
def test_a_stale_or_missing_input_holds_the_chair(stale, fault):
    env = envelope()
    drive(env, Motion(0.4, 0.0, Source.JOYSTICK), 30)
    res = env.apply(
        tick(0.6, odometry=(0.4, 0.0), **stale), Motion(0.4, 0.0, Source.JOYSTICK), frozenset()
    )
    assert res.hold
    assert (res.v, res.omega) == (0.0, 0.0)
    assert Stop.STALE_INPUT in res.stops
    assert fault in res.faults


@pytest.mark.safety("SR-STALE-01")
def test_inputs_just_inside_their_limit_are_fresh():
    env = envelope()
    res = env.apply(
        tick(1.0, joystick_age=0.039, range_age=0.159, odometry_age=0.069),
        Motion(0.2, 0.0, Source.JOYSTICK),
        frozenset(),
    )
    assert not res.hold


@pytest.mark.safety("SR-BUS-01")
@pytest.mark.parametrize("fault", ["bus_error_passive", "bus_off", "reader_dead"])
def test_bus_faults_hold(fault):
    env = envelope()
    res = env.apply(
        tick(0.0, faults=frozenset({fault})), Motion(0.2, 0.0, Source.JOYSTICK), frozenset()
    )
    assert res.hold
    assert Stop.BUS_FAULT in res.stops


def test_an_error_warning_is_a_fault_not_a_stop():
    env = envelope()
    res = env.apply(
        tick(0.0, faults=frozenset({"bus_error_warning"})),
        Motion(0.2, 0.0, Source.JOYSTICK),
        frozenset(),
    )
    assert not res.hold
    assert "bus_error_warning" in res.faults


@pytest.mark.safety("SR-CHARGE-01")
def test_charging_inhibits_driving():
    env = envelope()
    res = env.apply(tick(0.0, battery=(80, True)), Motion(0.2, 0.0, Source.JOYSTICK), frozenset())
    assert res.hold
    assert Stop.CHARGING in res.stops


@pytest.mark.safety("SR-BATT-01")
@pytest.mark.parametrize(
    ("battery", "fault"), [((15, False), "battery_low"), (None, "battery_stale")]
)
def test_a_low_or_stale_battery_halves_the_caps(battery, fault):
    env = envelope()
    res = drive(env, Motion(0.6, 0.0, Source.JOYSTICK), 200, battery=battery)[-1]
    assert res.v == pytest.approx(0.3)
    assert fault in res.faults
    assert not res.hold


@pytest.mark.safety("SR-POLICY-01")
@pytest.mark.parametrize("bad", [(math.nan, 0.0), (0.2, math.inf)])
def test_a_bad_policy_output_holds_with_a_fault(bad):
    env = envelope()
    res = env.apply(tick(0.0), Motion(bad[0], bad[1], Source.POLICY), frozenset())
    assert res.hold
    assert Stop.POLICY_FAULT in res.stops
    assert "policy_output" in res.faults


@pytest.mark.safety("SR-SPEED-01")
def test_a_runaway_holds_after_its_time():
    env = envelope()
    held = []
    for k in range(30):
        # commanded nothing, yet the chair moves at 0.3 m/s
        res = env.apply(
            tick(k * DT, odometry=(0.3, 0.0)), Motion(0.0, 0.0, Source.JOYSTICK), frozenset()
        )
        held.append(Stop.RUNAWAY in res.stops)
    first = held.index(True)
    assert first * DT == pytest.approx(0.2, abs=DT)
    assert all(held[first:])


@pytest.mark.safety("SR-SPEED-02")
def test_a_stall_holds_after_its_time():
    env = envelope()
    stops = []
    for k in range(150):
        # commanded forward, the wheels do not turn
        res = env.apply(
            tick(k * DT, odometry=(0.0, 0.0)), Motion(0.4, 0.0, Source.JOYSTICK), frozenset()
        )
        stops.append(Stop.SPEED_MISMATCH in res.stops)
    assert any(stops)
    assert not any(stops[:40])  # the command itself ramps up first


def test_holds_from_outside_hold_and_follow_the_measured_speed():
    env = envelope()
    drive(env, Motion(0.4, 0.0, Source.JOYSTICK), 50)
    res = env.apply(
        tick(1.0, odometry=(0.35, 0.0)),
        Motion(0.4, 0.0, Source.JOYSTICK),
        frozenset({Stop.ESTOP_PRESSED}),
    )
    assert res.hold
    assert (res.v, res.omega) == (0.0, 0.0)
    # driving resumes from the chair's real speed, not from zero
    res = env.apply(tick(1.02, odometry=(0.3, 0.0)), Motion(0.4, 0.0, Source.JOYSTICK), frozenset())
    assert res.v > 0.29


@pytest.mark.safety("SR-CAP-01")
def test_driving_resumes_within_the_caps_when_odometry_reads_over_one():
    # odometry is quantised and the motor overshoots: a chair turning at the cap may read
    # over it; the first command after a hold must still be one the codec accepts (a
    # command beyond a cap is refused there and becomes one more hold)
    env = envelope()
    cap = math.radians(45)
    over = (0.62, -(cap + 0.02))
    env.apply(
        tick(1.0, odometry=over), Motion(0.6, -cap, Source.JOYSTICK), frozenset({Stop.OBSTACLE})
    )
    res = env.apply(tick(1.02, odometry=over), Motion(0.6, -cap, Source.JOYSTICK), frozenset())
    assert not res.hold
    assert res.v <= 0.6
    assert abs(res.omega) <= cap


@pytest.mark.safety("SR-CAP-01")
def test_a_target_turning_back_near_a_cap_is_not_passed_beyond_it():
    # found in the demo: the turn rate rising to the cap, then the policy asks for much
    # less; the jerk-limited follower cannot reverse its acceleration at once and passed
    # the cap by 2.5e-4 rad/s, a command the codec refuses
    env = envelope()
    cap = math.radians(45)
    w, k = 0.0, 0
    while cap - w > 0.006:  # ramp up until just short of the cap, still accelerating
        k += 1
        res = env.apply(
            tick(k * DT, odometry=(0.1, w)), Motion(0.1, cap, Source.JOYSTICK), frozenset()
        )
        assert res.omega > w
        w = res.omega
    omegas = []
    for j in range(k + 1, k + 60):
        res = env.apply(
            tick(j * DT, odometry=(0.1, w)), Motion(0.1, 0.3, Source.JOYSTICK), frozenset()
        )
        omegas.append(res.omega)
        w = res.omega
    assert max(omegas) <= cap
    assert omegas[0] > cap - 0.006  # it did go on up first: the case the cap clamps
    assert omegas[-1] == pytest.approx(0.3)


def wall(distance):
    """Every segment sees a wall ``distance`` ahead of the laser (a head-on wall)."""
    angles = [-72, -36, 0, 36, 72]
    return tuple(min(FREE, distance / math.cos(math.radians(a))) for a in angles)


@pytest.mark.safety("SR-ZONE-01")
def test_the_slow_down_zone_brings_the_chair_to_a_stop_before_a_wall():
    env = envelope()
    v = w = 0.0
    x = 0.0
    wall_at = 2.0  # from the laser at the start
    for k in range(500):
        gap = wall_at - x
        res = env.apply(
            tick(k * DT, ranges=wall(gap), odometry=(v, w)),
            Motion(0.6, 0.0, Source.JOYSTICK),
            frozenset(),
        )
        v, w = (0.0, 0.0) if res.hold else (res.v, res.omega)
        x += v * DT
    front_gap = wall_at - x - 0.1  # the footprint reaches 0.1 m past the laser
    assert 0.0 < front_gap < 0.2
    assert v == 0.0


@pytest.mark.safety("SR-ZONE-05")
def test_a_zone_stop_has_hysteresis():
    env = envelope()
    # the chair stands at the edge of the stop zone (margin 5 cm past the 2 cm inflation);
    # the reading flickers by 1 cm across the edge
    gaps = [0.065, 0.075] * 40
    moved = 0
    for k, gap in enumerate(gaps):
        res = env.apply(
            tick(k * DT, ranges=wall(gap + 0.1)), Motion(0.3, 0.0, Source.JOYSTICK), frozenset()
        )
        moved += res.v > 0.0 and not res.hold
    assert moved <= 2  # no stop-and-go sawtooth


@pytest.mark.safety("SR-ZONE-04")
def test_an_invalid_segment_blocks_forward_motion():
    env = envelope()
    res = drive(env, Motion(0.4, 0.0, Source.JOYSTICK), 20, valid=(True, True, False, True, True))[
        -1
    ]
    assert res.v == 0.0


@pytest.mark.safety("SR-ZONE-03")
def test_a_reading_is_aged_by_the_distance_driven_since_its_stamp():
    fresh, old = envelope(), envelope()
    for env in (fresh, old):
        drive(env, Motion(0.5, 0.0, Source.JOYSTICK), 100, ranges=wall(3.5))
    motion = Motion(0.5, 0.0, Source.JOYSTICK)
    near = wall(0.5)
    a = fresh.apply(
        tick(2.0, ranges=near, range_age=0.01, odometry=(0.5, 0.0)), motion, frozenset()
    )
    b = old.apply(tick(2.0, ranges=near, range_age=0.15, odometry=(0.5, 0.0)), motion, frozenset())
    # the old reading was taken 0.14 s earlier at 0.5 m/s: 7 cm (+10 % odometry error) nearer
    near_fresh = float(a.limited_by.split()[2])
    near_old = float(b.limited_by.split()[2])
    assert near_fresh - near_old == pytest.approx(0.077, abs=0.015)


def _post_ranges(env, post):
    """The five segments' readings of a thin post at ``post`` (odometry frame), now."""
    pose = env.odometer.pose
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    dx, dy = post[0] - pose.x, post[1] - pose.y
    lx, ly = c * dx + s * dy - 0.2, -s * dx + c * dy  # from the laser mount (0.2, 0)
    bearing = math.atan2(ly, lx)
    out = [FREE] * 5
    if abs(bearing) <= math.pi / 2:
        out[min(4, int((bearing + math.pi / 2) / (math.pi / 5)))] = math.hypot(lx, ly)
    return tuple(out)


def _pass_a_post_then_turn_into_it(memory_path):
    """Drive past a post on the right until it is beside the chair, out of view, then ask
    for a sharp right turn into it: the closest the chair's centre comes to the post."""
    env = envelope(zones__memory_path=memory_path)
    post = (0.75, -0.36)
    t, v, w = 0.0, 0.0, 0.0
    while env.odometer.pose.x < 0.62:  # the post goes out of view past the mount
        inp = tick(t, ranges=_post_ranges(env, post), odometry=(v, w))
        result = env.apply(inp, Motion(0.2, 0.0, Source.JOYSTICK), frozenset())
        v, w, t = result.v, result.omega, t + DT
    for _ in range(40):  # stop beside it; the laser sees nothing now
        inp = tick(t, ranges=_post_ranges(env, post), odometry=(v, w))
        result = env.apply(inp, Motion(0.0, 0.0, Source.JOYSTICK), frozenset())
        v, w, t = result.v, result.omega, t + DT
    assert _post_ranges(env, post) == (FREE,) * 5
    x = post[0] - env.odometer.pose.x
    assert 0.0 < x < 0.2  # beside the chair, between the axle and the laser
    closest = math.inf
    for _ in range(200):
        inp = tick(t, ranges=_post_ranges(env, post), odometry=(v, w))
        result = env.apply(inp, Motion(0.1, -0.6, Source.JOYSTICK), frozenset())
        v, w, t = result.v, result.omega, t + DT
        pose = env.odometer.pose
        closest = min(closest, math.hypot(pose.x - post[0], pose.y - post[1]))
    return closest


@pytest.mark.safety("SR-ZONE-06")
def test_an_obstacle_that_left_the_view_at_its_edge_is_remembered_beside_the_chair():
    # the post passes out of view at the right edge and stands beside the chair, where
    # the laser never looks; a sharp right turn would sweep the chair (radius 0.3 m) over
    # it. Without the side memory the chair turns into it (the laser sees the post again
    # only when the turn brings it back into view, too close to stop) ...
    assert _pass_a_post_then_turn_into_it(memory_path=0.0) < 0.3
    # ... with it, the turn is refused before the chair reaches the post
    assert _pass_a_post_then_turn_into_it(memory_path=1.5) > 0.3 + 0.02


@pytest.mark.safety("SR-ZONE-06")
def test_a_remembered_obstacle_is_not_forgotten_while_the_chair_stands_beside_it():
    # issue #9 E1: a chair creeping beside a pillar forgot its corner after 30 s (the
    # memory's time limit) and crept into it; standing does not move what is beside it
    env = envelope()
    side = (0.33, FREE, FREE, FREE, FREE)
    clear = (FREE,) * 5
    t, v, w = 0.0, 0.0, 0.0
    post = (0.0, 0.0)
    for k in range(60):  # drive past a post on the right: seen, then beside, out of view
        inp = tick(t, ranges=side if k < 30 else clear, odometry=(v, w))
        result = env.apply(inp, Motion(0.2 if k < 40 else 0.0, 0.0, Source.JOYSTICK), frozenset())
        if k == 29:  # the post's nearest point, where the right segment's edge saw it
            post = (env.odometer.pose.x + 0.2, -0.33)
        v, w, t = result.v, result.omega, t + DT
    assert post[0] > env.odometer.pose.x  # beside the chair, between the axle and the laser
    while t < 120.0:  # two minutes at standstill, nothing in view
        env.apply(tick(t, ranges=clear), Motion(0.0, 0.0, Source.JOYSTICK), frozenset())
        t += DT
    closest = math.inf
    for _ in range(150):  # then the stick asks for a sharp right turn, into the post
        inp = tick(t, ranges=clear, odometry=(v, w))
        result = env.apply(inp, Motion(0.1, -0.6, Source.JOYSTICK), frozenset())
        v, w, t = result.v, result.omega, t + DT
        pose = env.odometer.pose
        closest = min(closest, math.hypot(pose.x - post[0], pose.y - post[1]))
    assert closest > 0.3  # the chair's radius: no contact (it was 0.165 m)


@pytest.mark.safety("SR-ZONE-06")
def test_the_side_memory_of_a_standing_chair_stays_small():
    from paretochair.daemon.obstacles import SideMemory  # noqa: PLC0415
    from paretochair.daemon.retrace import Pose  # noqa: PLC0415
    from paretochair.daemon.zones import View, segment_windows  # noqa: PLC0415

    cfg = config()
    laser = cfg.chair.laser
    memory = SideMemory(
        segment_windows(laser),
        View(laser.mount, laser.fov / 2, laser.range),
        path=1.5,
        reach=1.5,
    )
    ranges = np.array([0.33, np.inf, np.inf, np.inf, 0.5])
    for k in range(20 * 3600):  # an hour of range frames at standstill
        memory.observe(k * 0.05, Pose(0.0, 0.0, 0.0), 0.0, ranges)
    assert len(memory) == 2
    # driving on keeps what passes the edges, and forgets it after memory_path
    for k in range(200):
        x = 0.01 * k
        memory.observe(3600.0 + k * 0.05, Pose(x, 0.0, 0.0), x, ranges)
    assert 2 < len(memory) <= 2 * 151


@pytest.mark.safety("SR-ZONE-06")
def test_a_remembered_point_the_laser_sees_past_does_not_wedge_the_chair():
    # issue #9 E1, the demo's balanced phase: the left segment read 0.26 m (its nearest
    # return somewhere in 54-90 degrees), so the side memory kept the worst case, a point
    # at the left edge. A turn on the spot brought that point into view, where the laser
    # saw nothing; driving on, it left the view again beside the chair, at the inflated
    # footprint's edge, and held the policy's straight-ahead command for good.
    env = envelope()
    t, v, w = 0.0, 0.0, 0.0
    clear = (FREE,) * 5

    def step(ranges, motion):
        nonlocal t, v, w
        result = env.apply(tick(t, ranges=ranges, odometry=(v, w)), motion, frozenset())
        v, w, t = result.v, result.omega, t + DT
        return result

    for _ in range(5):
        step((FREE, FREE, FREE, FREE, 0.26), Motion(0.0, 0.0, Source.JOYSTICK))
    while env.odometer.pose.theta < math.radians(100):  # the point swings into view
        step(clear, Motion(0.0, 0.5, Source.JOYSTICK))
    for _ in range(50):
        step(clear, Motion(0.0, 0.0, Source.JOYSTICK))
    start = env.odometer.path
    held = sum(step(clear, Motion(0.3, 0.0, Source.POLICY)).hold for _ in range(150))
    assert held == 0
    assert env.odometer.path - start > 0.5  # it was 0.0: held on every tick


def test_the_side_memory_drops_a_point_only_where_the_laser_sees_past_it():
    from paretochair.daemon.obstacles import SideMemory  # noqa: PLC0415
    from paretochair.daemon.retrace import Pose  # noqa: PLC0415
    from paretochair.daemon.zones import View, segment_windows  # noqa: PLC0415

    laser = config().chair.laser

    def memory_after(reading_in_view):
        memory = SideMemory(
            segment_windows(laser),
            View(laser.mount, laser.fov / 2, laser.range),
            path=1.5,
            reach=1.5,
        )
        # a point kept at the left edge, 0.5 m from the laser (the mount is at x = 0.2)
        memory.observe(0.0, Pose(0.0, 0.0, 0.0), 0.0, np.array([np.inf] * 4 + [0.5]))
        # turned 30 degrees left on the spot: the point lies in segment 4's window
        # (54-90 degrees) again, at 56 degrees and 0.40 m from the laser
        ranges = np.array([np.inf] * 4 + [reading_in_view])
        memory.observe(0.05, Pose(0.0, 0.0, math.radians(30)), 0.0, ranges)
        return len(memory)

    assert memory_after(np.inf) == 0  # nothing in range there: dropped
    assert memory_after(1.0) == 1  # seen past: dropped (the new edge point is kept)
    assert memory_after(0.40) == 2  # seen there: kept
    assert memory_after(0.3) == 2  # something nearer: the point may be behind it
    assert memory_after(np.nan) == 1  # an invalid reading proves nothing: kept


@pytest.mark.safety("SR-ZONE-01")
@pytest.mark.parametrize("segment", range(5))
def test_a_command_the_zones_let_through_is_not_then_held_by_the_hard_check(segment):
    # issue #9 E1, review doubt (a): the zones judged the requested arc, but the chair
    # drives the follower's output (another v/ω ratio while it ramps up), and the next
    # tick's hard check judges that, against readings aged by one more tick and side
    # memory points that a turn moves out of view. Zones accept, hard check holds, zones
    # accept ...: hold-and-release cycles. With one unchanging scene (nothing new to see)
    # and a policy asking for every turn, no command sent may be held the tick after.
    # (Before the fix: 34 hold onsets over these 150 runs; now none.)
    onsets = 0
    for distance, v_req, w_req in itertools.product(
        (0.45, 0.6, 0.8), (0.3, 0.6), (-0.6, -0.3, 0.0, 0.3, 0.6)
    ):
        env = envelope()
        ranges = [FREE] * 5
        ranges[segment] = distance
        v = w = 0.0
        held_before = False
        for k in range(100):
            result = env.apply(
                tick(k * DT, ranges=tuple(ranges), odometry=(v, w)),
                Motion(v_req, w_req, Source.POLICY),
                frozenset(),
            )
            held = result.hold and Stop.OBSTACLE in result.stops
            onsets += held and not held_before
            held_before = held
            v, w = result.v, result.omega
    assert onsets == 0
