"""The simulated chair as a CAN node (hardware in the loop): ``paretochair sim run``.

A :class:`HilNode` stands in for every node of the real chair but the daemon — the
e-stop node, the joystick module, the range node and the motor controller / power
module (the DBC's ``EStop``, ``Joystick``, ``Ranges``, ``Motor``) — plus the simulator
itself (``Sim``), so that the daemon cannot tell it from the chair:

- it *publishes*, each at its nominal period read from the DBC (``GenMsgCycleTime``),
  every message those nodes send: e-stop state (released unless pressed through the
  API, ``--estop`` or a fault), e-stop reset requests while the reset key is held (API
  :meth:`HilNode.hold_estop_reset`, or SIGUSR1 on the command line), the joystick
  (a scripted user of :mod:`paretochair.sim.joystick`, its enable / dead-man and
  profile buttons, and the redundant inverted copies), the range segments of
  :meth:`PymunkChair.scan` (a segment whose window is blocked reads 0 and is flagged
  invalid; a free one reports the laser's range, valid, as the DBC says), odometry (the
  measured v, ω), the battery (:class:`~paretochair.sim.motor.BatteryModel`), a
  heartbeat per simulated node, and the simulation clock. Every frame carries the
  protection the DBC gives it: E2E counters and CRCs from
  :class:`~paretochair.drivers.writer.FrameEncoder` (Battery, heartbeats with an advancing
  uptime and SimClock included); with the authenticated profile (``HilConfig.auth``, the
  key files of the groups ``estop_state`` and ``estop_reset`` to sign and ``command`` to
  verify) the e-stop state and reset go out as ``EStopStateAuth`` / ``EStopResetAuth``
  with their sync frames, on the simulation clock. Every send uses ``timeout=0``: a
  full queue is counted, never waited on.
- it *applies* the velocity commands its validating
  :class:`~paretochair.drivers.receiver.Receiver` trusts (with the authenticated profile
  only ``VelocityCommandAuth`` frames whose MAC verifies), through the motor
  controller's state machine (:mod:`paretochair.sim.motor`: command time-out, ramp-down,
  brakes, e-stop relay) and the chair's own acceleration limits (rule 3 of
  :mod:`paretochair.sim.shuttle`).

**Time.** One simulation step lasts the SimClock period of the DBC ("one frame per
simulation step", 10 ms), which divides every other period; the pymunk chair is
stepped at that period too. The node is always the time master: after each step it
publishes the step's frames in identifier order and then ``SimClock`` with the new
simulated time, so a daemon that ticks on the clock (like ROS's ``use_sim_time``) sees
the sensor data of an instant before the instant itself. The receiver stamps frames
with the *simulation* clock, so command ages and E2E time-outs are simulated seconds.
The node never waits for the daemon. ``speed`` paces the steps on the monotonic clock
(:class:`~paretochair.sim.pacing.StepPacer`: drift-free deadlines, overruns counted):
1 is real time, 2 twice as fast, ``math.inf`` (``--speed max``) not paced at all, which
runs as fast as the bus takes frames (after a step whose send found the queue full it
yields for a millisecond rather than drop frames on every step).

**Faults** (:mod:`paretochair.sim.faults`) are scheduled from the config or injected
through :meth:`HilNode.inject` at any time; each start and end is logged.

**Order of one step** k (simulated time t = k·dt before it): API events are applied;
faults start or end at t; the motor controller decides from the newest trusted command
and the e-stop relay; the chair moves one step; t becomes (k+1)·dt; the battery, the
score (laps, contacts) and the trajectory are updated; the messages due at step k are
sent in identifier order, then flood / error frames, then SimClock(t).

The node owns its bus (when it opened it from a :class:`BusConfig`), its receiver
(and the receiver's Notifier thread) and its frame log; :meth:`HilNode.close` releases
them, and is idempotent. API calls (e-stop, charging, buttons, faults) are thread-safe:
they are queued and applied at the start of the next step.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType, TracebackType
from typing import Self

import can
import numpy as np

from ..drivers.bus import BusConfig, CanBus, open_bus
from ..drivers.canlog import check_log_path, log_writer
from ..drivers.codec import Codec, RangeBinding
from ..drivers.decoder import DecodeCounts, RejectReason
from ..drivers.e2e import E2EConfig, e2e_crc
from ..drivers.errors import DriverError
from ..drivers.messages import (
    Battery as BatteryFrame,
)
from ..drivers.messages import (
    EStopReset,
    EStopState,
    EStopSwitch,
    Joystick,
    MessageValue,
    NodeState,
    Odometry,
    RangeGroup,
    RangeSegment,
    SimClock,
    VelocityCommand,
)
from ..drivers.protocol import MessageSpec
from ..drivers.receiver import Receiver, ReceiverConfig
from ..drivers.secoc import AuthConfig
from ..drivers.writer import FrameWriter, SendResult, make_frame
from .errors import SimError
from .faults import (
    Corruption,
    Fault,
    FaultInjector,
    FaultRecord,
    FaultTargets,
    StuckMode,
    out_of_range_raw,
)
from .joystick import FULL_SCALE, DriveToGoalUser, Surroundings, make_user
from .motor import (
    BatteryModel,
    BatteryState,
    BrakeCause,
    MotorConfig,
    MotorController,
    MotorStatus,
)
from .pacing import PacingStats, StepPacer
from .pymunk_backend import PymunkChair, ShuttleScore, StepInfo
from .shuttle import ShuttleRules
from .trajectory import Trajectory, TrajectoryRecorder
from .world import Pose, World

log = logging.getLogger(__name__)

#: The DBC nodes the HIL node stands in for (each has a heartbeat).
SIMULATED_NODES = ("EStop", "Joystick", "Ranges", "Motor", "Sim")
#: What its receiver consumes: the daemon's frames.
CONSUMED = ("VelocityCommand", "DaemonStatus", "HeartbeatDaemon")
#: How long the reset key is held by default, s (ten frames at the 20 ms period).
RESET_HOLD = 0.2
#: Pause of an unpaced run after a step whose send found the queue full, s.
QUEUE_FULL_BACKOFF = 0.001
#: Writer labels of frames that belong to no DBC message.
JUNK, ERROR_FRAME = "junk", "error-frame"


class HilError(SimError, RuntimeError):
    """The HIL node cannot be built or used as asked."""


def parse_speed(text: str) -> float:
    """``real-time`` -> 1, ``max`` -> infinity, else a factor > 0 (``2`` = twice as fast).

    Raises:
        HilError: anything else.
    """
    word = text.strip().lower()
    if word in ("real-time", "realtime"):
        return 1.0
    if word == "max":
        return math.inf
    try:
        value = float(word)
    except ValueError:
        raise HilError(f"speed {text!r}: expected real-time, max or a factor > 0") from None
    if not (math.isfinite(value) and value > 0):
        raise HilError(f"speed {text!r}: a factor must be finite and > 0")
    return value


@dataclass(frozen=True)
class HilConfig:
    """How the simulated chair behaves on the bus."""

    joystick: str = "none"
    """Scripted joystick user (``drive-to-goal``, ``random``, ``none``)."""
    seed: int = 0
    """Seed of every random stream (user, sensor noise, fault payloads)."""
    speed: float = 1.0
    """Pacing: 1 = real time, 2 = twice as fast, ``math.inf`` = as fast as possible."""
    motor: MotorConfig = field(default_factory=MotorConfig)
    """Command time-out and decelerations of the motor controller."""
    battery: BatteryModel = field(default_factory=BatteryModel)
    """The battery's charge and drain."""
    estop_pressed: bool = False
    """The e-stop is pressed at the start."""
    charging: bool = False
    """The charger is connected at the start (driving inhibited)."""
    enable_button: bool = False
    """The joystick's enable / dead-man button is held."""
    faults: tuple[Fault, ...] = ()
    """Faults scheduled from the start (times in simulated seconds)."""
    e2e: E2EConfig = field(default_factory=E2EConfig)
    """The receiver's E2E state machine (its time-outs run on the simulation clock)."""
    max_lag_steps: int = 10
    """Paced runs: steps behind schedule after which the pacer stops catching up."""
    auth: AuthConfig | None = None
    """The authenticated profile (None: plain E2E): key files of ``estop_state`` and
    ``estop_reset`` (signed, as the e-stop node) and ``command`` (verified, as the motor
    controller); its trip file, if any, is the simulated e-stop node's."""

    def __post_init__(self) -> None:
        if isinstance(self.speed, bool) or not (
            isinstance(self.speed, int | float) and self.speed > 0 and not math.isnan(self.speed)
        ):
            raise HilError(f"HilConfig.speed must be > 0 (inf: unpaced), got {self.speed!r}")
        if self.max_lag_steps < 1:
            raise HilError(f"HilConfig.max_lag_steps must be >= 1, got {self.max_lag_steps}")


@dataclass(frozen=True)
class HilSummary:
    """What a run did."""

    world: str
    """World name."""
    steps: int
    """Simulation steps taken."""
    dt: float
    """Simulated seconds per step."""
    wall_time: float
    """Wall-clock seconds spent in :meth:`HilNode.run` (and stepping)."""
    laps: int
    """Goals reached (shuttle-run legs)."""
    contact_steps: int
    """Steps in contact with an obstacle."""
    pose: Pose
    """Final pose."""
    commands_received: int
    """Trusted velocity commands (accepted by the receiver)."""
    commands_rejected: Mapping[RejectReason, int]
    """Velocity-command frames the receiver rejected, by reason."""
    other_rejected: int
    """Other frames the receiver rejected (unknown identifiers, other messages)."""
    motor: MotorStatus
    """State machine counters and braking events."""
    frames_sent: Mapping[str, int]
    """Frames sent per message (``junk`` and ``error-frame`` for injected ones)."""
    send_failures: Mapping[SendResult, int]
    """Sends that failed, by result (a full queue is counted, not waited on)."""
    faults: tuple[FaultRecord, ...]
    """Every scheduled or injected fault and what happened to it."""
    pacing: PacingStats | None
    """Deadline statistics of the last paced run (None: unpaced)."""
    battery: float
    """Final state of charge, %."""
    log_errors: int
    """Frames the log writer failed to write."""
    stopped_by: str | None = None
    """What ended the run early (a signal name), if anything."""

    @property
    def sim_time(self) -> float:
        """Simulated seconds."""
        return self.steps * self.dt

    @property
    def speed_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.sim_time / self.wall_time if self.wall_time > 0 else math.inf

    def lines(self) -> list[str]:
        """The summary as printed at exit."""
        m = self.motor
        out = [
            f"{self.world}: {self.steps} steps, {self.sim_time:.2f} s simulated in "
            f"{self.wall_time:.2f} s ({self.speed_factor:.1f}x real time)"
            + (f", stopped by {self.stopped_by}" if self.stopped_by else ""),
            f"laps {self.laps}, contact steps {self.contact_steps}, final pose "
            f"({self.pose.x:.3f}, {self.pose.y:.3f}, {math.degrees(self.pose.theta):.1f} deg), "
            f"battery {self.battery:.2f} %",
            f"commands received {self.commands_received}, applied {m.commands_applied}, "
            f"inconsistent {m.inconsistent_commands}, rejected "
            f"{sum(self.commands_rejected.values())}"
            + "".join(f", {r}: {n}" for r, n in sorted(self.commands_rejected.items()))
            + f"; other frames rejected {self.other_rejected}",
            f"motor {m.state}, command timeouts {m.timeouts}, peak deceleration "
            f"{m.peak_decel():.3f} m/s^2 ({m.peak_alpha_decel():.3f} rad/s^2)",
        ]
        for event in m.events:
            if event.cause is BrakeCause.TIMEOUT and event.standstill_at is not None:
                out.append(
                    f"  timeout braking from {event.v_start:.3f} m/s at t={event.began_at:.3f} s:"
                    f" standstill {event.time_to_standstill:.3f} s after the last command, "
                    f"peak {event.peak_decel:.3f} m/s^2"
                )
        sent = sum(self.frames_sent.values())
        failed = sum(self.send_failures.values())
        out.append(
            f"frames sent {sent}, send failures {failed}"
            + "".join(f", {r}: {n}" for r, n in sorted(self.send_failures.items()))
        )
        if self.pacing is not None:
            p = self.pacing
            out.append(
                f"pacing {1 / p.period:.0f} Hz: lateness p50 {p.lateness_p50 * 1e3:.3f} ms, "
                f"p99 {p.lateness_p99 * 1e3:.3f} ms, max {p.lateness_max * 1e3:.3f} ms; "
                f"overruns {p.overruns}, resyncs {p.resyncs} ({p.skipped} periods skipped)"
            )
        out.append(f"faults injected {len(self.faults)}")
        out += [f"  {record.describe()}" for record in self.faults]
        if self.log_errors:
            out.append(f"frame log: {self.log_errors} frames could not be written")
        return out


@dataclass(frozen=True)
class _MismatchedJoystick:
    """A joystick value to send with redundant copies that disagree (a stuck-joystick fault)."""

    value: Joystick


Outgoing = MessageValue | _MismatchedJoystick


@dataclass(frozen=True)
class _Periodic:
    name: str
    spec: MessageSpec
    every: int  # steps
    phase: int
    produce: Callable[[], list[Outgoing]]


class _FrameLog(can.Listener):
    """A python-can log writer fed from two threads (received frames and sent ones)."""

    def __init__(self, path: Path, channel: str) -> None:
        try:
            self._writer = log_writer(path)  # candump -l, ASC or BLF by suffix
        except DriverError as err:
            raise HilError(f"{path}: cannot write the frame log: {err}") from err
        self.path = path
        self._channel = channel
        self._lock = threading.Lock()
        self.errors = 0
        self._stopped = False

    def on_message_received(self, msg: can.Message) -> None:
        # Never raise: an exception here would count as a receive error of the receiver.
        with self._lock:
            if self._stopped:
                return
            try:
                self._writer.on_message_received(msg)
            except Exception:
                self.errors += 1

    def sent(self, frame: can.Message) -> None:
        """Log a frame this node sent."""
        frame.timestamp = time.time()
        frame.is_rx = False
        frame.channel = self._channel
        self.on_message_received(frame)

    def stop(self) -> None:
        with self._lock:
            if self._stopped:
                return
            self._stopped = True
            self._writer.stop()


def fault_targets(codec: Codec) -> FaultTargets:
    """The messages and nodes a HIL node on ``codec``'s protocol sends and simulates.

    Messages are named by their plain (E2E) profile; with the authenticated profile a
    fault on ``EStopState`` hits the ``EStopStateAuth`` frames that carry its value.
    """
    sent = {
        name: spec
        for name, spec in codec.protocol.messages.items()
        if set(spec.senders) & set(SIMULATED_NODES) and not spec.authenticated
    }
    return FaultTargets(MappingProxyType(sent), SIMULATED_NODES)


class HilNode:
    """The simulated chair on a CAN bus (see the module docstring).

    Args:
        world: The course and the chair (its control period is replaced by the node's
            step, the DBC's SimClock period).
        bus: Where to publish: a :class:`BusConfig` (opened and owned by the node), or
            an open bus (not closed by the node).
        config: Behaviour (user, speed, motor, battery, faults, ...).
        codec: The protocol (default: the shipped DBC).
        log_path: Write every frame received and sent to this ``.blf`` / ``.asc`` file.

    Raises:
        HilError: the protocol does not fit (a period that is no multiple of the step,
            a message the node cannot produce, too few range segments in the DBC), the
            joystick user or a fault is invalid, or the bus / log cannot be opened.
    """

    def __init__(
        self,
        world: World,
        bus: BusConfig | CanBus | can.BusABC,
        config: HilConfig | None = None,
        *,
        codec: Codec | None = None,
        log_path: str | Path | None = None,
    ) -> None:
        self.config = cfg = config if config is not None else HilConfig()
        self.codec = codec if codec is not None else Codec()
        protocol = self.codec.protocol
        try:
            self.dt = protocol.message(SimClock.MESSAGE).cycle_time
        except DriverError as err:
            raise HilError(f"the protocol has no simulation clock: {err}") from err
        self.world = dataclasses.replace(world, control_period=self.dt)
        self.targets = fault_targets(self.codec)
        faults = tuple(self.targets.check(f) for f in cfg.faults)
        user_rng, noise_rng, fault_rng = np.random.default_rng(cfg.seed).spawn(3)
        self.chair = PymunkChair(self.world, noise_rng)
        self.user = make_user(cfg.joystick, self.world, user_rng)
        if isinstance(self.user, DriveToGoalUser):
            # plan both routes now: no paced step should spend ~10 ms planning one
            for target in (self.world.goal, (self.world.start.x, self.world.start.y)):
                self.user.field(target)
        self.motor = MotorController(cfg.motor, self.dt)
        self.battery = BatteryState(cfg.battery, world.chair, charging=cfg.charging)
        self.score = ShuttleScore(self.world, ShuttleRules())
        self._recorder = TrajectoryRecorder(self.world, self.chair.pose)
        self._faults = FaultInjector(fault_rng)
        for fault in faults:
            self._faults.add(fault, 0.0)
        self._groups = self._range_groups()
        self._schedule = self._build_schedule()
        self._clock_spec = protocol.message(SimClock.MESSAGE)

        self._k = 0
        self._time = 0.0
        self._wall = 0.0
        self._estop = cfg.estop_pressed
        self._enable = cfg.enable_button
        self._profile_until = -1.0
        self._reset_until = -1.0
        self._rays = self.chair.scan().rays
        self._last_info: StepInfo | None = None
        self._events: queue.SimpleQueue[Callable[[], None]] = queue.SimpleQueue()
        self._pacing: PacingStats | None = None
        self._queue_full = False
        self._closed = False
        self._final_counts: DecodeCounts | None = None

        self._own_bus: CanBus | None = None
        self._log: _FrameLog | None = None
        self._receiver: Receiver | None = None
        try:
            if isinstance(bus, BusConfig):
                self._own_bus = open_bus(bus)
                raw: can.BusABC = self._own_bus.bus
            else:
                raw = bus.bus if isinstance(bus, CanBus) else bus
            self._raw_bus = raw
            self._writer = FrameWriter(raw, self.codec, cfg.auth, clock=self._now)
            if log_path is not None:
                self._log = _FrameLog(check_log_path(log_path), str(raw.channel_info))
            self._receiver = Receiver(
                raw,
                ReceiverConfig(e2e=cfg.e2e, messages=CONSUMED, auth=cfg.auth),
                self.codec,
                clock=self._now,
                listeners=() if self._log is None else (self._log,),
            )
        except BaseException:
            self.close()
            raise

    # ----------------------------------------------------------------- set-up

    def _range_groups(self) -> list[tuple[int, list[int]]]:
        """(group, segment indices) of every Ranges group that carries a world segment."""
        binding = self.codec.bindings[RangeGroup.MESSAGE]
        if not isinstance(binding, RangeBinding):  # pragma: no cover - the codec binds it so
            raise HilError("the protocol's Ranges message is not a segment-group message")
        n = self.world.laser.segments
        groups = [(g, [i for i, _, _ in segs]) for g, segs in sorted(binding.groups.items())]
        carried = {i for _, idx in groups for i in idx}
        missing = sorted(set(range(n)) - carried)
        if missing:
            raise HilError(
                f"world {self.world.name!r} has {n} laser segments but the protocol carries "
                f"only segments {sorted(carried)} (add segment groups to the DBC)"
            )
        return [(g, idx) for g, idx in groups if any(i < n for i in idx)]

    def _build_schedule(self) -> list[_Periodic]:
        producers: dict[str, Callable[[], list[Outgoing]]] = {
            EStopState.MESSAGE: self._estop_frame,
            EStopReset.MESSAGE: self._reset_frame,
            Joystick.MESSAGE: self._joystick_frame,
            RangeGroup.MESSAGE: self._range_frames,
            Odometry.MESSAGE: self._odometry_frame,
            BatteryFrame.MESSAGE: self._battery_frame,
        }
        nodes = set(self.codec.heartbeat_nodes)
        lost = [n for n in SIMULATED_NODES if n not in nodes]
        if lost:
            raise HilError(f"the protocol has no heartbeat for simulated node(s) {lost}")
        heartbeat_of = {
            self.codec.spec_for(self.codec.heartbeat(n, NodeState.OPERATIONAL, 0.0)).name: n
            for n in SIMULATED_NODES
        }
        schedule: list[_Periodic] = []
        for name, spec in sorted(self.targets.messages.items(), key=lambda kv: kv[1].frame_id):
            if name == SimClock.MESSAGE:
                continue
            ratio = spec.cycle_time / self.dt
            every = round(ratio)
            if every < 1 or abs(ratio - every) > 1e-9:
                raise HilError(
                    f"{self.codec.protocol.source}: period of {name} "
                    f"({spec.cycle_time * 1e3:g} ms) is not a multiple of the simulation step "
                    f"({self.dt * 1e3:g} ms, the SimClock period)"
                )
            if name in heartbeat_of:
                node = heartbeat_of[name]
                # heartbeats of independent nodes are not in phase on a real bus
                phase = SIMULATED_NODES.index(node) % every
                schedule.append(_Periodic(name, spec, every, phase, self._heartbeat(node)))
            elif name in producers:
                schedule.append(_Periodic(name, spec, every, 0, producers[name]))
            else:
                raise HilError(
                    f"{self.codec.protocol.source}: the HIL node cannot produce {name} "
                    f"(sent by {', '.join(spec.senders)})"
                )
        return schedule

    # ----------------------------------------------------------------- clock & state

    def _now(self) -> float:
        return self._time

    @property
    def sim_time(self) -> float:
        """Simulated seconds since the start."""
        return self._time

    @property
    def steps(self) -> int:
        """Steps taken."""
        return self._k

    @property
    def receiver(self) -> Receiver:
        """The node's validating receiver (the daemon's frames)."""
        if self._receiver is None:
            raise HilError("the HIL node is closed")
        return self._receiver

    @property
    def pose(self) -> Pose:
        """The chair's true pose."""
        return self.chair.pose

    @property
    def velocity(self) -> tuple[float, float]:
        """Applied (v, ω) of the last step."""
        return self.chair.velocity

    @property
    def time(self) -> float:
        """The simulated time of the next step, s (the last SimClock frame sent)."""
        return self._time

    @property
    def estop_pressed(self) -> bool:
        """The e-stop is pressed (API / config) or an e-stop fault is active."""
        return self._estop or self._faults.estop() is not None

    @property
    def faults(self) -> FaultInjector:
        """The fault injector (read its records; inject through :meth:`inject`)."""
        return self._faults

    # ----------------------------------------------------------------- API (thread-safe)

    def press_estop(self) -> None:
        """Press the e-stop: the motor controller brakes at the emergency deceleration."""
        self._events.put(lambda: setattr(self, "_estop", True))

    def release_estop(self) -> None:
        """Release the e-stop (the daemon still needs a reset request to unlatch)."""
        self._events.put(lambda: setattr(self, "_estop", False))

    def hold_estop_reset(self, seconds: float = RESET_HOLD) -> None:
        """Hold the reset key switch for ``seconds``: EStopReset frames at their period."""
        if not (math.isfinite(seconds) and seconds > 0):
            raise HilError(f"hold_estop_reset: seconds must be > 0, got {seconds!r}")
        self._events.put(lambda: setattr(self, "_reset_until", self._time + seconds))

    def set_charging(self, charging: bool) -> None:
        """Connect or disconnect the charger (driving is inhibited while charging)."""
        self._events.put(lambda: setattr(self.battery, "charging", bool(charging)))

    def set_enable_button(self, held: bool) -> None:
        """Hold or release the joystick's enable / dead-man button."""
        self._events.put(lambda: setattr(self, "_enable", bool(held)))

    def press_profile(self, seconds: float = RESET_HOLD) -> None:
        """Press the joystick's profile button for ``seconds``."""
        if not (math.isfinite(seconds) and seconds > 0):
            raise HilError(f"press_profile: seconds must be > 0, got {seconds!r}")
        self._events.put(lambda: setattr(self, "_profile_until", self._time + seconds))

    def inject(self, fault: Fault) -> Fault:
        """Schedule ``fault`` (times in simulated seconds; a past start begins at once).

        Returns:
            The fault with its names in DBC spelling.

        Raises:
            FaultSpecError: it names something the node does not send or simulate.
        """
        checked = self.targets.check(fault)
        self._events.put(lambda: self._faults.add(checked, self._time))
        return checked

    def summary_between_steps(self, timeout: float) -> HilSummary | None:
        """The summary taken by the stepping thread between two steps (None: no step came
        within ``timeout`` wall s): every frame it counts went out before the SimClock
        frame of :attr:`HilSummary.steps` · ``dt``, none after it."""
        taken: queue.Queue[HilSummary] = queue.Queue(maxsize=1)
        self._events.put(lambda: taken.put(self.summary()))
        try:
            return taken.get(timeout=timeout)
        except queue.Empty:
            return None

    def end_faults(self, kind: str | None = None) -> None:
        """End the active faults (of ``kind``) at the next step."""

        def end() -> None:
            self._faults.end(self._time, kind)

        self._events.put(end)

    # ----------------------------------------------------------------- stepping

    def step(self) -> StepInfo:
        """One simulation step (see "Order of one step" in the module docstring).

        Raises:
            HilError: the node is closed.
        """
        if self._closed:
            raise HilError("the HIL node is closed")
        t_wall = time.perf_counter()
        while True:
            try:
                self._events.get_nowait()()
            except queue.Empty:
                break
        now = self._time
        for frame in self._faults.update(now):
            self._send_frame(frame, ERROR_FRAME)
        estop = self.estop_pressed
        inhibited = self.battery.charging or self.battery.empty
        command = self.receiver.snapshot().command
        act = self.motor.decide(now, command, estop=estop, inhibited=inhibited)
        info = self.chair.step(act.v, act.omega, accel=act.accel, alpha=act.alpha)
        k = self._k
        self._k = k + 1
        self._time = self._k * self.dt
        self.motor.settle(self._time, info.v, info.omega)
        self.battery.update(self.dt, info.v, info.omega)
        self.score.update(info)
        self._recorder.add(info, self.score.laps)
        self._last_info = info
        self._queue_full = False
        for item in self._schedule:
            if k % item.every == item.phase:
                for value in item.produce():
                    self._send(item.spec, value)
        for frame in self._faults.injected_frames(self.dt):
            self._send_frame(frame, ERROR_FRAME if frame.is_error_frame else JUNK)
        self._send(self._clock_spec, SimClock(self._time))
        self._wall += time.perf_counter() - t_wall
        return info

    def run(
        self,
        *,
        steps: int | None = None,
        duration: float | None = None,
        stop: threading.Event | None = None,
    ) -> HilSummary:
        """Step until ``steps`` (or ``duration`` simulated seconds) are done or ``stop`` is set.

        Paced by ``config.speed`` (see the module docstring); never waits for commands.

        Raises:
            HilError: both or a bad ``steps`` / ``duration``, or the node is closed.
        """
        if steps is not None and duration is not None:
            raise HilError("run: give steps or duration, not both")
        if duration is not None:
            if not (math.isfinite(duration) and duration >= 0):
                raise HilError(f"run: duration must be >= 0 s, got {duration!r}")
            steps = round(duration / self.dt)
        if steps is not None and steps < 0:
            raise HilError(f"run: steps must be >= 0, got {steps}")
        speed = self.config.speed
        pacer = (
            StepPacer(self.dt / speed, max_lag=self.config.max_lag_steps)
            if math.isfinite(speed)
            else None
        )
        taken = 0
        if pacer is not None:
            pacer.start()
        t0 = time.perf_counter()
        busy = self._wall
        while steps is None or taken < steps:
            if stop is not None and stop.is_set():
                break
            if pacer is not None and not pacer.wait(stop):
                break
            self.step()
            taken += 1
            if pacer is None and self._queue_full:
                time.sleep(QUEUE_FULL_BACKOFF)
        # wall time of the run: the loop's, not the sum of the steps' (which it replaces)
        self._wall = busy + (time.perf_counter() - t0)
        if pacer is not None:
            self._pacing = pacer.stats()
        return self.summary()

    # ----------------------------------------------------------------- producers

    def _estop_frame(self) -> list[Outgoing]:
        fault = self._faults.estop()
        if fault is not None:
            self._faults.count_estop_frame()
            return [EStopState(fault)]
        return [EStopState(EStopSwitch.PRESSED if self._estop else EStopSwitch.RELEASED)]

    def _reset_frame(self) -> list[Outgoing]:
        return [EStopReset()] if self._time <= self._reset_until + 1e-9 else []

    def _joystick_frame(self) -> list[Outgoing]:
        view = Surroundings(self.chair.pose, self._rays, self.score.target)
        x, y = self.user.deflect(view)
        value = Joystick(
            x=_deflection(x),
            y=_deflection(y),
            enable=self._enable,
            profile=self._time <= self._profile_until + 1e-9,
        )
        stuck = self._faults.stuck_joystick(value)
        if stuck is None:
            return [value]
        how, frozen = stuck
        if how is StuckMode.FROZEN:
            return [frozen]
        return [_MismatchedJoystick(value)]

    def _range_frames(self) -> list[Outgoing]:
        scan = self.chair.scan()
        self._rays = scan.rays
        n = scan.segments.shape[0]
        invalid = self._faults.invalid_segments(n)
        spec = self.codec.protocol.message(RangeGroup.MESSAGE)
        out: list[Outgoing] = []
        for group, indices in self._groups:
            segments = []
            for i in indices:
                sig = spec.signals[f"range_{i}"]
                if i >= n:  # a slot the world's laser does not fill
                    segments.append(RangeSegment(i, 0.0, False))
                    continue
                d = float(scan.segments[i])
                valid = math.isfinite(d) and d > 0.0 and i not in invalid
                d = min(max(d, sig.minimum), sig.maximum) if math.isfinite(d) else 0.0
                segments.append(RangeSegment(i, d, valid))
            out.append(RangeGroup(group, tuple(segments)))
        return out

    def _odometry_frame(self) -> list[Outgoing]:
        info = self._last_info
        if info is None:
            return [Odometry(0.0, 0.0)]
        spec = self.codec.protocol.message(Odometry.MESSAGE)
        return [
            Odometry(
                _clip(info.v_measured, spec, "v"),
                _clip(info.omega_measured, spec, "omega"),
            )
        ]

    def _battery_frame(self) -> list[Outgoing]:
        return [BatteryFrame(self.battery.percent, self.battery.charging)]

    def _heartbeat(self, node: str) -> Callable[[], list[Outgoing]]:
        def produce() -> list[Outgoing]:
            if self._faults.heartbeat_stopped(node):
                return []
            return [self.codec.heartbeat(node, NodeState.OPERATIONAL, self._time)]

        return produce

    # ----------------------------------------------------------------- sending

    def _send(self, spec: MessageSpec, value: Outgoing) -> None:
        name = spec.name
        if self._faults.dropped(name):
            return
        encoder = self._writer.encoder
        if isinstance(value, _MismatchedJoystick):
            frame = encoder.encode(value.value, advance=False)
            frame = self._repack(spec, frame, _mismatch_copies(spec, frame, self.codec))
            wire = spec
        else:
            wire = encoder.wire_spec(value)  # the authenticated variant, with the profile
            frame = encoder.encode(value, advance=False)
        for sync_name, sync in encoder.pop_syncs():  # a new epoch goes out first
            if not self._faults.dropped(sync_name):
                self._send_frame(sync, sync_name)
        how = self._faults.corruption(name)
        if how is not None:
            frame = self._corrupt(wire, frame, how)
        if self._send_frame(frame, wire.name) and not self._faults.counter_frozen(name):
            encoder.advance(wire.name)

    def _send_frame(self, frame: can.Message, label: str) -> bool:
        result = self._writer.send_frame(frame, label)
        if result is SendResult.SENT:
            if self._log is not None:
                self._log.sent(frame)
            return True
        if result is SendResult.QUEUE_FULL:
            self._queue_full = True
        return False

    def _repack(
        self, spec: MessageSpec, frame: can.Message, changes: dict[str, int]
    ) -> can.Message:
        protocol = self.codec.protocol
        raw = protocol.decode_raw(spec, frame.data)
        raw.update(changes)
        data = protocol.pack(spec, raw)
        if spec.crc_byte is not None:
            data[spec.crc_byte] = e2e_crc(spec.frame_id, data, spec.crc_byte)
        return make_frame(spec, bytes(data))

    def _corrupt(self, spec: MessageSpec, frame: can.Message, how: Corruption) -> can.Message:
        data = bytearray(frame.data)
        if how is Corruption.CRC and spec.crc_byte is not None:
            data[spec.crc_byte] ^= 0xFF
            return make_frame(spec, bytes(data))
        if how is Corruption.CRC and spec.authenticated:  # its integrity check is the MAC
            data[-1] ^= 0xFF
            return make_frame(spec, bytes(data))
        if how is Corruption.LENGTH:
            return make_frame(spec, bytes(data[:-1]) if len(data) > 1 else bytes(data) + b"\0")
        bad = out_of_range_raw(spec)
        if bad is None:  # refused when the fault was checked
            return frame
        return self._repack(spec, frame, {bad[0]: bad[1]})

    # ----------------------------------------------------------------- results

    def trajectory(self) -> Trajectory:
        """The run's trajectory so far (one row per step, the start included)."""
        return self._recorder.finish()

    def summary(self, stopped_by: str | None = None) -> HilSummary:
        """What the run did so far."""
        counts = (
            self._receiver.snapshot().health.counts
            if self._receiver is not None
            else self._final_counts
        )
        rejected: Counter[RejectReason] = Counter()
        other = 0
        received = 0
        if counts is not None:
            # either profile: the plain command or its authenticated variant
            auth = self.codec.authenticated_spec(VelocityCommand.MESSAGE)
            commands = {VelocityCommand.MESSAGE} | ({auth.name} if auth is not None else set())
            received = sum(counts.accepted.get(name, 0) for name in commands)
            for (message, reason), n in counts.rejected.items():
                if message in commands:
                    rejected[reason] += n
                else:
                    other += n
        stats = self._writer.stats()
        return HilSummary(
            world=self.world.name,
            steps=self._k,
            dt=self.dt,
            wall_time=self._wall,
            laps=self.score.laps,
            contact_steps=self.score.contact_steps,
            pose=self.chair.pose,
            commands_received=received,
            commands_rejected=MappingProxyType(dict(rejected)),
            other_rejected=other,
            motor=self.motor.status(),
            frames_sent=stats.sent,
            send_failures=stats.failed,
            faults=tuple(self._faults.records()),
            pacing=self._pacing,
            battery=self.battery.charge,
            log_errors=0 if self._log is None else self._log.errors,
            stopped_by=stopped_by,
        )

    # ----------------------------------------------------------------- lifetime

    def close(self) -> None:
        """Stop the receiver, finish the frame log, close an owned bus (idempotent).

        Before that, each simulated node sends one last heartbeat in state ``stopping``
        so the daemon can tell a deliberate end from a dead chair.
        """
        if self._closed:
            return
        self._closed = True
        if self._receiver is not None:
            # one step on, so the uptime advances even past a heartbeat of this very step
            uptime = self._time + self.dt
            for item in self._schedule:
                if item.name.startswith("Heartbeat"):
                    node = item.spec.senders[0]
                    value = self.codec.heartbeat(node, NodeState.STOPPING, uptime)
                    try:
                        self._send(item.spec, value)
                    except Exception:  # closing must not fail on a broken bus
                        log.exception("final heartbeat of %s not sent", node)
            self._receiver.close()
            self._final_counts = self._receiver.snapshot().health.counts
            self._receiver = None
        if self._log is not None:
            self._log.stop()
        if self._own_bus is not None:
            self._own_bus.close()

    def __enter__(self) -> Self:
        """Return self."""
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        """Close."""
        self.close()


def _mismatch_copies(spec: MessageSpec, frame: can.Message, codec: Codec) -> dict[str, int]:
    raw = codec.protocol.decode_raw(spec, frame.data)
    # the complement with its lowest bit flipped: never the complement
    return {copy.name: ~raw[original.name] ^ 1 for copy, original in spec.redundant_pairs()}


def _deflection(value: float) -> int:
    if not math.isfinite(value):
        return 0
    return round(min(max(value, -FULL_SCALE), FULL_SCALE))


def _clip(value: float, spec: MessageSpec, signal: str) -> float:
    sig = spec.signals[signal]
    if not math.isfinite(value):
        return 0.0
    return min(max(value, sig.minimum), sig.maximum)
