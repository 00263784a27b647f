"""The safety envelope: policy-independent limits on every command the chair receives.

One :meth:`SafetyEnvelope.apply` per command tick turns a requested motion (from the
joystick, shared control or a policy) into the command that is sent. In order:

1. **Holds.** Any stop reason — from the mode machine (e-stop, latch, interlocks) or
   found here (stale input, bus fault, charging, runaway, stall, a bad policy output) —
   sends ``drive_enable = 0`` with zero velocities: the motor controller then ramps down
   at its hold deceleration and brakes.
2. **Caps.** Speed, reverse speed and turn rate (reduced by ``battery.low_factor`` while
   the battery is low or its frame is stale); policies never reverse; |v·ω| ≤ ``tip_max``
   against tipping (the turn rate gives way).
3. **Blind motion.** Reversing and the tail swinging out are motions the laser cannot
   see (:func:`~paretochair.daemon.zones.blind_motion`): allowed at normal caps only into
   the retrace buffer; elsewhere only from the joystick in manual mode and at
   ``blind_v_max`` / ``blind_omega_max``; a policy's turn is straightened instead.
4. **Zones** (:mod:`~paretochair.daemon.zones`). The command is scaled along its own arc
   so that it could stop, planning at ``comfort_decel``, before
   ``margin`` short of the first obstacle point on its path (reaction: the next tick and
   the jerk ramp, at least the stop zone's); the stop at the zone's edge
   has hysteresis (it ends only once the path is ``hysteresis`` clearer). Separately,
   the chair's *measured* motion must be able to stop at the hold deceleration with a
   reaction time that covers a dead daemon (command period + the motor's command
   time-out); if not, it is held at once — the stop zone.
5. **Acceleration and jerk.** A jerk-limited follower on v and on ω: the acceleration
   changes by at most ``jerk·T`` per tick and is planned to reach zero as the target is
   reached, so the command never overshoots.
6. **What the chair will drive.** The follower's output runs on another arc than the
   request while it ramps (another v/ω ratio), and the chair moves from its measured
   motion towards it. That output, and the arc halfway from the measured motion to it,
   must pass the stop zone's rule against the obstacle points as the next tick will see
   them; otherwise the output is scaled down along its arc (:meth:`_check_driven`), so a
   command the zones accept is not then held by the stop zone.

The envelope keeps its own state (previous command and acceleration, the odometer and
retrace buffer, the zone stop, the speed-mismatch timers) and is deterministic: the same
inputs give the same outputs bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from .config import DaemonConfig
from .inputs import TickInput
from .obstacles import SideMemory
from .reasons import Stop
from .retrace import Odometer, advance
from .timing import Timing
from .zones import (
    PRESS_TOLERANCE,
    REACH_SLACK,
    AgedReading,
    ObstacleGeometry,
    Paths,
    Shape,
    View,
    blind_motion,
    point_speed,
    segment_windows,
    stopping_scale,
    stopping_travel,
    sweep,
    tail_points,
)

#: A policy's command the zones slow below this share is steered round the obstacle.
STEER_BELOW = 0.9
#: Turn-rate changes tried when steering, rad/s.
STEER_STEPS = (0.15, -0.15, 0.3, -0.3, 0.5, -0.5, 0.8, -0.8)
#: Steering is used only when it gains at least this factor of headway.
STEER_GAIN = 1.1
#: Measured speeds below these count as standstill (m/s, rad/s).
STANDSTILL_V = 0.01
STANDSTILL_OMEGA = 0.02


class Source(StrEnum):
    """Where a requested motion comes from."""

    JOYSTICK = "joystick"
    """Manual mode: the user's stick."""
    SHARED = "shared"
    """Shared mode: the user's command steered and slowed by a policy."""
    POLICY = "policy"
    """Autonomous mode: a policy drives."""


@dataclass(frozen=True, slots=True)
class Motion:
    """A requested motion."""

    v: float
    """Forward speed, m/s."""
    omega: float
    """Turn rate, rad/s (positive left)."""
    source: Source
    """Who asks."""
    omega_range: tuple[float, float] | None = None
    """Shared control: the turn rates the user's command leaves the policy (the envelope
    steers only within them)."""


@dataclass(frozen=True, slots=True)
class EnvelopeResult:
    """The command to send and why it is what it is."""

    v: float
    """m/s."""
    omega: float
    """rad/s."""
    hold: bool
    """True: send ``drive_enable = 0`` (v and ω are then 0)."""
    stops: frozenset[Stop]
    """Stop reasons found by the envelope (besides those handed in)."""
    limited_by: str | None
    """What limits the speed now (None: nothing)."""
    faults: frozenset[str]
    """Faults found by the envelope."""


class SafetyEnvelope:
    """See the module docstring.

    Args:
        config: The daemon config (``envelope``, ``chair``).
        timing: Periods and stale limits.
    """

    def __init__(self, config: DaemonConfig, timing: Timing) -> None:
        self._env = env = config.envelope
        self._chair = chair = config.chair
        self._timing = timing
        self._dt = timing.command
        zones = env.zones
        self._shape = Shape.of(chair.footprint)
        self._inflated = Shape.of(chair.footprint, zones.inflation)
        self._radius = self._inflated.bounding_radius
        self._paths = Paths(self._radius, zones.path_step, zones.lookahead)
        # pressing a point already inside the inflated outline is tolerated only this deep
        self._press_limit = max(zones.inflation - PRESS_TOLERANCE, 0.0)
        self._tail = tail_points(self._shape)
        self._windows = segment_windows(chair.laser)
        self._mount = chair.laser.mount
        self._view = View(chair.laser.mount, chair.laser.fov / 2, chair.laser.range)
        self._obstacles = ObstacleGeometry(
            self._windows, self._mount, self._inflated, math.radians(zones.bearing_step_deg)
        )
        # the stop zone covers a dead daemon: the command sent now may be the last one, and
        # the motor applies it until its time-out before the hold ramp. The slow-down zone
        # plans with the next tick and the jerk ramp; never shorter than the stop zone's
        # reaction, so that its limit is the stricter one at every speed (no stop-and-go)
        self._react_hard = timing.command + chair.command_timeout
        self._react_comfort = max(timing.command + zones.comfort_decel / env.jerk, self._react_hard)
        self.odometer = Odometer(
            env.retrace.length, env.retrace.spacing, env.retrace.spacing / max(self._radius, 0.1)
        )
        self._sides = SideMemory(
            self._windows,
            self._view,
            path=zones.memory_path,
            reach=self._radius + zones.lookahead,
            odometry_error=zones.odometry_error,
        )
        self._readings: tuple[AgedReading, ...] = ()  # this tick's
        self._v = 0.0
        self._omega = 0.0
        self._a_v = 0.0
        self._a_omega = 0.0
        self._zone_stopped = False
        self._runaway_since: float | None = None
        self._stall_since: float | None = None
        self._v_expected = 0.0
        self._omega_expected = 0.0
        self._last_odometry: tuple[float, float] = (0.0, 0.0)

    # ------------------------------------------------------------------ queries

    @property
    def measured(self) -> tuple[float, float]:
        """The newest measured (v, ω)."""
        return self._last_odometry

    def at_standstill(self) -> bool:
        """The measured motion is below the standstill thresholds."""
        v, w = self._last_odometry
        return abs(v) < STANDSTILL_V and abs(w) < STANDSTILL_OMEGA

    # ------------------------------------------------------------------ the tick

    def apply(
        self, inp: TickInput, motion: Motion, holds: frozenset[Stop], *, enabled: bool = True
    ) -> EnvelopeResult:
        """The command for this tick.

        Args:
            inp: This tick's inputs.
            motion: The requested motion (ignored while anything holds the chair).
            holds: Stop reasons from outside the envelope (modes, latch, interlocks).
            enabled: False while nothing may drive at all (e.g. standby): a hold.
        """
        now = inp.now
        odo = inp.odometry
        odo_fresh = odo is not None and now - odo.stamp <= self._timing.odometry
        if odo is not None and odo_fresh:
            self._last_odometry = (odo.v, odo.omega)
        v_m, w_m = self._last_odometry
        self.odometer.update(now, v_m, w_m)

        stops: set[Stop] = set()
        faults: set[str] = set()
        self._check_inputs(inp, odo_fresh, stops, faults)
        self._check_mismatch(now, v_m, w_m, stops, faults)
        factor = self._battery_factor(inp, stops, faults)
        if not math.isfinite(motion.v) or not math.isfinite(motion.omega):
            stops.add(Stop.POLICY_FAULT)
            faults.add("policy_output")

        readings = self._readings = self._aged_readings(inp)
        points, owners = self._obstacle_points(inp, readings)
        # the measured motion must be able to stop at the hold deceleration
        hard = self._hard_check(v_m, w_m, points, owners)
        if hard is not None:
            stops.add(Stop.OBSTACLE)

        if stops or holds or not enabled:
            return self._hold(stops, faults, hard)

        v, w, limited = self._caps(motion, factor)
        v, w, blind = self._blind(v, w, motion.source, factor)
        v, w, zone = self._zones(motion, v, w, points, owners, factor)
        if zone is not None and v == 0.0 and w == 0.0 and self._zone_stopped:
            return self._hold({Stop.OBSTACLE}, faults, zone)
        v, w = self._follow(v, w)
        v, w, driven = self._check_driven(inp, v, w, v_m, w_m)
        if driven is not None and v == 0.0 and w == 0.0:
            self._zone_stopped = True  # nothing the chair would drive is free: a zone stop
            return self._hold({Stop.OBSTACLE}, faults, driven)
        self._expect(v, w, enabled=True)
        why = zone or driven or blind or limited
        return EnvelopeResult(v, w, False, frozenset(), why, frozenset(faults))

    # ------------------------------------------------------------------ pieces

    def _hold(self, stops: set[Stop], faults: set[str], why: str | None) -> EnvelopeResult:
        # the motor ramps down by itself; follow the measured motion so that driving
        # resumes from what the chair really does — within the caps: odometry is
        # quantised (and may read a little over a cap), and a command that started from
        # beyond a cap would be refused by the codec and turn into one more hold
        v_m, w_m = self._last_odometry
        env = self._env
        self._v = min(max(v_m, -env.v_reverse_max), env.v_max)
        self._omega = min(max(w_m, -env.omega_max), env.omega_max)
        self._a_v = self._a_omega = 0.0
        self._expect(0.0, 0.0, enabled=False)
        return EnvelopeResult(0.0, 0.0, True, frozenset(stops), why, frozenset(faults))

    def _check_inputs(
        self, inp: TickInput, odo_fresh: bool, stops: set[Stop], faults: set[str]
    ) -> None:
        t, now = self._timing, inp.now
        stale = []
        if inp.joystick is None or now - inp.joystick.stamp > t.joystick:
            stale.append("joystick")
        if any(r is None or now - r.stamp > t.ranges for r in inp.ranges):
            stale.append("ranges")
        if not odo_fresh:
            stale.append("odometry")
        if stale:
            stops.add(Stop.STALE_INPUT)
            faults.update(f"stale_{name}" for name in stale)
        bus = inp.driver_faults & {"bus_error_passive", "bus_off", "reader_dead", "tx_error"}
        if bus:
            stops.add(Stop.BUS_FAULT)
        faults.update(inp.driver_faults)
        if inp.battery is not None and inp.battery.charging:
            stops.add(Stop.CHARGING)

    def _battery_factor(self, inp: TickInput, stops: set[Stop], faults: set[str]) -> float:
        rules = self._env.battery
        bat = inp.battery
        if bat is None or inp.now - bat.stamp > self._timing.battery:
            faults.add("battery_stale")
            return rules.low_factor
        if bat.percent <= rules.low_percent:
            faults.add("battery_low")
            return rules.low_factor
        return 1.0

    def _check_mismatch(
        self, now: float, v_m: float, w_m: float, stops: set[Stop], faults: set[str]
    ) -> None:
        rules = self._env.mismatch
        v_e, w_e = self._v_expected, self._omega_expected
        over_v = abs(v_m) - abs(v_e) > rules.runaway_tolerance or (
            v_m * v_e < 0 and abs(v_m) > rules.runaway_tolerance
        )
        over_w = abs(w_m) - abs(w_e) > rules.runaway_omega_tolerance
        if over_v or over_w:
            if self._runaway_since is None:
                self._runaway_since = now
            if now - self._runaway_since >= rules.runaway_time - 1e-9:
                stops.add(Stop.RUNAWAY)
                faults.add("runaway")
        else:
            self._runaway_since = None
        under = abs(v_e) - abs(v_m) > rules.stall_tolerance
        if under:
            if self._stall_since is None:
                self._stall_since = now
            if now - self._stall_since >= rules.stall_time - 1e-9:
                stops.add(Stop.SPEED_MISMATCH)
                faults.add("speed_mismatch")
        else:
            self._stall_since = None

    def _expect(self, v: float, w: float, *, enabled: bool) -> None:
        """Advance the model of what the chair should do under the command sent."""
        chair, dt = self._chair, self._dt
        if enabled:
            a, alpha = chair.accel_max, chair.alpha_max
        else:
            v, w = 0.0, 0.0
            a, alpha = chair.hold_decel, chair.hold_alpha_decel
        # min/max, not np.clip: the same value for the finite commands that reach here,
        # at a fraction of the cost (twice a tick)
        self._v_expected += min(max(v - self._v_expected, -a * dt), a * dt)
        self._omega_expected += min(max(w - self._omega_expected, -alpha * dt), alpha * dt)

    def _aged_readings(
        self, inp: TickInput, more_driven: float = 0.0, more_turned: float = 0.0
    ) -> tuple[AgedReading, ...]:
        """Every segment's reading aged by the path driven (and heading turned) since its
        stamp, plus ``more_driven`` / ``more_turned`` (the next tick's, when predicting)."""
        zones = self._env.zones
        full = self._chair.laser.range
        out = []
        moved: dict[float, tuple[float, float]] = {}  # the segments of a frame share a stamp
        for i, r in enumerate(inp.ranges):
            if r is None or not r.valid:
                out.append(AgedReading(i, 0.0, 0.0, False))
                continue
            if r.distance >= full * 0.999:
                out.append(AgedReading(i, full, 0.0, True))
                continue
            since = moved.get(r.stamp)
            if since is None:
                since = moved[r.stamp] = self.odometer.since(r.stamp)
            driven, turned = since
            driven, turned = driven + more_driven, turned + more_turned
            d = r.distance - driven * (1.0 + zones.odometry_error)
            out.append(AgedReading(i, max(d, 0.0), turned, False))
        return tuple(out)

    def _obstacle_points(
        self, inp: TickInput, readings: tuple[AgedReading, ...]
    ) -> tuple[np.ndarray, np.ndarray]:
        """The zone check's obstacle points: the newest readings, plus the side memory."""
        full = self._chair.laser.range * 0.999
        stamps = [r.stamp for r in inp.ranges if r is not None]
        newest = max(stamps, default=None)
        if newest is not None and self._sides.takes(newest):  # a new frame: remember it
            ranges = np.array(
                [
                    np.nan
                    if r is None or not r.valid or r.stamp != newest
                    else (np.inf if r.distance >= full else r.distance)
                    for r in inp.ranges
                ]
            )
            self._sides.observe(newest, self.odometer.pose_at(newest), self.odometer.path, ranges)
        points, owners = self._obstacles.points(readings)
        extra, extra_owners = self._sides.points(self.odometer.pose)
        if not len(extra):
            return points, owners
        return np.vstack([points, extra]), np.concatenate([owners, extra_owners])

    def _hard_check(self, v: float, w: float, points: np.ndarray, owners: np.ndarray) -> str | None:
        if point_speed(v, w, self._radius) < 1e-3 or v < 0:
            return None  # reversing is governed by the retrace buffer, not the laser
        chair, zones = self._chair, self._env.zones
        need = stopping_travel(
            v, w, self._radius, self._react_hard, chair.hold_decel, chair.hold_alpha_decel
        )
        poses = self._paths.poses(v, w, need + zones.margin)
        found = sweep(poses, points, owners, self._inflated, zones.path_step, self._press_limit)
        if found.free >= need + zones.margin:
            return None
        return _zone_text(found.segment, found.range)

    def _caps(self, motion: Motion, factor: float) -> tuple[float, float, str | None]:
        env = self._env
        v_cap, rev_cap = env.v_max * factor, env.v_reverse_max * factor
        w_cap = env.omega_max * factor
        v, w = motion.v, motion.omega
        if motion.source is not Source.JOYSTICK:
            v = max(v, 0.0)  # policies never reverse
        limited = None
        if v > v_cap or v < -rev_cap or abs(w) > w_cap:
            limited = "battery" if factor < 1.0 else "caps"
        v = min(max(v, -rev_cap), v_cap)
        w = min(max(w, -w_cap), w_cap)
        if abs(v * w) > env.tip_max:
            w = math.copysign(env.tip_max / abs(v), w)
            limited = "tipping"
        return v, w, limited

    def _blind(
        self, v: float, w: float, source: Source, factor: float
    ) -> tuple[float, float, str | None]:
        if point_speed(v, w, self._radius) < 1e-6:
            return v, w, None
        env = self._env
        if not self._is_blind(v, w):
            return v, w, None
        if source is Source.JOYSTICK:
            bv, bw = env.blind_v_max * factor, env.blind_omega_max * factor
            scale = min(1.0, bv / abs(v) if v else 1.0, bw / abs(w) if w else 1.0)
            return v * scale, w * scale, "blind motion"
        return max(v, 0.0), 0.0, "tail swing"

    def _is_blind(self, v: float, w: float) -> bool:
        zones = self._env.zones
        travel = stopping_travel(
            v, w, self._radius, self._react_comfort, zones.comfort_decel, self._chair.alpha_max
        )
        poses = self._paths.poses(v, w, max(travel, 2 * zones.path_step))
        retrace = self.odometer.retrace_poses()
        return blind_motion(
            poses, self._tail, self._shape, retrace, self._env.retrace.tolerance, self._view
        )

    def _zone_scale(
        self, v: float, w: float, points: np.ndarray, owners: np.ndarray, margin: float
    ) -> tuple[float, str | None]:
        """The scale the zones allow for (v, ω) along its arc, and what limits it."""
        zones, chair = self._env.zones, self._chair
        poses = self._paths.poses(v, w, zones.lookahead)
        found = sweep(poses, points, owners, self._inflated, zones.path_step, self._press_limit)
        s_comfort = stopping_scale(
            v,
            w,
            self._radius,
            found.free,
            margin,
            self._react_comfort,
            zones.comfort_decel,
            chair.alpha_max,
        )
        s_hard = stopping_scale(
            v,
            w,
            self._radius,
            found.free,
            margin,
            self._react_hard,
            chair.hold_decel,
            chair.hold_alpha_decel,
        )
        s = min(s_comfort, s_hard)
        return s, None if s >= 1.0 else _zone_text(found.segment, found.range)

    def _zones(
        self,
        motion: Motion,
        v: float,
        w: float,
        points: np.ndarray,
        owners: np.ndarray,
        factor: float,
    ) -> tuple[float, float, str | None]:
        speed = point_speed(v, w, self._radius)
        if v < 0 or speed < 1e-6:
            self._zone_stopped = self._zone_stopped and speed < 1e-6
            return v, w, None
        zones = self._env.zones
        margin = zones.margin + (zones.hysteresis if self._zone_stopped else 0.0)
        s, why = self._zone_scale(v, w, points, owners, margin)
        if motion.source is not Source.JOYSTICK and s < STEER_BELOW and v > 0:
            # a policy drives: steer round the obstacle rather than only slow down
            v, w, s, why = self._steer(motion, v, w, s, why, points, owners, margin, factor)
        self._zone_stopped = s <= 0.0
        if s >= 1.0:
            return v, w, None
        return v * s, w * s, why

    def _steer(
        self,
        motion: Motion,
        v: float,
        w: float,
        s: float,
        why: str | None,
        points: np.ndarray,
        owners: np.ndarray,
        margin: float,
        factor: float,
    ) -> tuple[float, float, float, str | None]:
        """The turn-rate change (within the caps and the shared-control bounds) that lets
        the policy's command make the most headway; the request itself on a tie."""
        w_cap = self._env.omega_max * factor
        low, high = motion.omega_range if motion.omega_range is not None else (-w_cap, w_cap)
        low, high = max(low, -w_cap), min(high, w_cap)
        best = (s * v, 0.0, w, s, why)
        for dw in STEER_STEPS:
            wc = w + dw
            if not low - 1e-12 <= wc <= high + 1e-12 or abs(v * wc) > self._env.tip_max:
                continue
            sc, whyc = self._zone_scale(v, wc, points, owners, margin)
            gain = sc * v
            if gain > best[0] * STEER_GAIN + 1e-9 and not self._is_blind(v, wc):
                best = (gain, abs(dw), wc, sc, whyc)
        _, dw_used, wc, sc, whyc = best
        if dw_used == 0.0:
            return v, w, s, why
        return v, wc, sc, f"{whyc or 'zone'} (steered)"

    def _check_driven(
        self, inp: TickInput, v: float, w: float, v_m: float, w_m: float
    ) -> tuple[float, float, str | None]:
        """Judge what the chair will drive: the follower's output, not the request.

        The zones judge the requested arc; the jerk-limited follower reaches it over
        several ticks along other arcs (another v/ω ratio), and the chair moves from its
        measured motion towards the command meanwhile. The hard check of the next tick
        judges that measured motion against the readings aged by one more tick. So the
        command, and the arc halfway between the measured motion and it, must pass the
        hard check's rule against the obstacle points as the next tick will see them (the
        readings aged and widened by one tick of the faster of the two motions, the side
        memory from the pose the command reaches); if one does not, the command is scaled
        down along its arc until it does (and a command scaled to nothing is a zone stop)
        (issue #9 E1, review doubt (a): otherwise the zones accept a command that the hard
        check then holds, tick after tick).
        """
        if v <= 0.0 or point_speed(v, w, self._radius) < 1e-3:
            return v, w, None
        dt = self._dt
        if self._nothing_within_reach(v, w, v_m, w_m):
            return v, w, None
        readings = self._aged_readings(inp, max(abs(v), abs(v_m)) * dt, max(abs(w), abs(w_m)) * dt)
        points, owners = self._obstacles.points(readings)
        extra, extra_owners = self._sides.points(advance(self.odometer.pose, v, w, dt))
        if len(extra):
            points = np.vstack([points, extra])
            owners = np.concatenate([owners, extra_owners])
        scale, why = self._driven_scale(v, w, points, owners)
        mid_v, mid_w = (v + v_m) / 2.0, (w + w_m) / 2.0
        off_arc = abs(mid_v * w - mid_w * v) > 1e-6 * max(1.0, abs(v) + abs(w))
        if off_arc and mid_v > 0.0 and point_speed(mid_v, mid_w, self._radius) >= 1e-3:
            s_mid, why_mid = self._driven_scale(mid_v, mid_w, points, owners)
            if s_mid < scale:
                scale, why = s_mid, why_mid
        if scale >= 1.0:
            return v, w, None
        v_new, w_new = v * scale, w * scale
        # the follower goes on from what is sent, at rest (as after a hold)
        self._v, self._omega = v_new, w_new
        self._a_v = self._a_omega = 0.0
        return v_new, w_new, f"{why or 'zone'} (driven arc)"

    def _nothing_within_reach(self, v: float, w: float, v_m: float, w_m: float) -> bool:
        """No obstacle point of the next tick can lie on the stretch of path the driven
        check sweeps (a lower bound on their distance from the chair: readings age by at
        most one tick's travel, every point of a window lies within the mount's offset of
        its range, the side memory moves by at most that travel): the check would pass."""
        chair, zones = self._chair, self._env.zones
        mid_v, mid_w = (v + v_m) / 2.0, (w + w_m) / 2.0
        longest = max(
            stopping_travel(
                a, b, self._radius, self._react_hard, chair.hold_decel, chair.hold_alpha_decel
            )
            for a, b in ((v, w), (mid_v, mid_w))
        )
        reach = self._radius + REACH_SLACK + longest + zones.margin + zones.path_step
        move = max(abs(v), abs(v_m)) * self._dt
        nearest = (
            min((r.distance for r in self._readings if not r.free), default=math.inf)
            - move * (1.0 + zones.odometry_error)
            - math.hypot(*self._mount)
        )
        if nearest <= reach:
            return False
        return self._sides.nearest(self.odometer.pose) - move > reach

    def _driven_scale(
        self, v: float, w: float, points: np.ndarray, owners: np.ndarray
    ) -> tuple[float, str | None]:
        """The scale of (v, ω) along its arc that passes the hard check's rule against
        ``points`` (the next tick's)."""
        chair, zones = self._chair, self._env.zones
        reaction, margin = self._react_hard, zones.margin
        need = stopping_travel(
            v, w, self._radius, reaction, chair.hold_decel, chair.hold_alpha_decel
        )
        poses = self._paths.poses(v, w, need + margin)
        found = sweep(poses, points, owners, self._inflated, zones.path_step, self._press_limit)
        if found.free >= need + margin:
            return 1.0, None
        s = stopping_scale(
            v,
            w,
            self._radius,
            found.free,
            margin,
            reaction,
            chair.hold_decel,
            chair.hold_alpha_decel,
        )
        return s, _zone_text(found.segment, found.range)

    def _follow(self, v: float, w: float) -> tuple[float, float]:
        env, dt = self._env, self._dt
        self._v, self._a_v = _jerk_limited(self._v, self._a_v, v, env.accel, env.jerk, dt)
        self._omega, self._a_omega = _jerk_limited(
            self._omega, self._a_omega, w, env.alpha, env.angular_jerk, dt
        )
        # A target that turns back while the follower still accelerates towards the old
        # one is passed by up to a jerk step (the acceleration cannot reverse at once):
        # never beyond a cap, though — the codec would refuse the command, and the chair
        # would get one more hold instead.
        v_cap, w_cap = env.v_max, env.omega_max
        if not -env.v_reverse_max <= self._v <= v_cap:
            self._v, self._a_v = min(max(self._v, -env.v_reverse_max), v_cap), 0.0
        if not -w_cap <= self._omega <= w_cap:
            self._omega, self._a_omega = min(max(self._omega, -w_cap), w_cap), 0.0
        return self._v, self._omega


def _zone_text(segment: int | None, distance: float) -> str:
    if segment is None:
        return "zone"
    return f"zone seg{segment} {distance:.2f} m"


def _jerk_limited(
    x: float, a: float, target: float, a_max: float, j_max: float, dt: float
) -> tuple[float, float]:
    """One step of a jerk-limited follower of ``target``: the new (value, acceleration).

    The acceleration moves toward the largest one that can still be brought back to zero
    (at ``j_max``, step by step) by the time the target is reached, capped at ``a_max``;
    it changes by at most ``j_max·dt``. A step that would pass the target lands on it
    (a change of at most about one jerk step, as the braking curve plans for it).
    """
    gap = target - x
    # the largest acceleration that, ramped down by j·dt per step, covers at most the gap:
    # a²/(2j) + a·dt/2 = |gap| (the discrete braking curve; sqrt(2j|gap|) would overshoot)
    half = j_max * dt / 2.0
    brake = -half + math.sqrt(half * half + 2.0 * j_max * abs(gap))
    want = math.copysign(min(a_max, brake), gap) if gap else 0.0
    a_new = min(max(want, a - j_max * dt), a + j_max * dt)
    a_new = min(max(a_new, -a_max), a_max)
    x_new = x + a_new * dt
    if (target - x_new) * gap < 0 or gap == 0.0:
        return target, (target - x) / dt
    return x_new, a_new
