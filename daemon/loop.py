"""The control loop: ticker → snapshot → tick → command frame, from one thread.

Each iteration waits for the next command tick (:mod:`.clock`), takes the receiver's
snapshot and the requests the control port queued, runs the
:class:`~paretochair.daemon.tick.Controller`, and sends its command frame at once,
without blocking (``timeout=0``): a frozen loop sends nothing, and the motor controller
brakes on its own after its command time-out. The ``DaemonStatus`` frame and the
daemon's heartbeat go out at their DBC periods from the same loop. Then the observers
(status for Zenoh, the tick recorder, the latch store, the audit log, systemd's
watchdog) see the tick — each must return quickly.

A tick whose command went out more than ``loop.deadline`` after its due time is a
deadline miss; ticks the ticker had to skip count as misses too. An exception inside a
tick is caught: the loop sends a hold (``drive_enable = 0``) in its place and counts it.

Stopping (:meth:`ControlLoop.request_stop`, SIGTERM / SIGINT through the service): the
ticks carry ``shutdown``, so the chair is held on the hold ramp; once it is measured at
standstill (or after ``shutdown_timeout``), three more hold frames in standby go out and
:meth:`ControlLoop.run` returns. When the clock stops while stopping (a simulator that died
under ``--sim-clock``), a wait longer than ``STOP_CLOCK_WAIT`` wall seconds ends the
sequence at once: one shutdown tick and the three holds go out, and ``run`` returns.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace

from ..drivers.codec import Codec
from ..drivers.errors import EncodeError
from ..drivers.messages import DaemonStatus, MessageValue, Mode, NodeState, VelocityCommand
from ..drivers.messages import StopReason as DbcStopReason
from ..drivers.receiver import Receiver
from ..drivers.writer import CommandWriter, FrameWriter, SendResult
from .clock import Ticker
from .inputs import Request, TickInput, read_inputs
from .reasons import DBC_CODE, Stop
from .tick import Controller, Decision

log = logging.getLogger(__name__)

#: Hold frames sent in standby after standstill when stopping.
FINAL_HOLDS = 3
#: Wall seconds the stop sequence waits for a tick before it goes on without one: a
#: simulator that died (``--sim-clock``) stops the clock that drives the sequence, and a
#: daemon asked to stop must still send its holds and exit, not wait for time to move.
STOP_CLOCK_WAIT = 1.0
#: Queued requests beyond this are refused by the port (flood protection).
MAX_QUEUED = 64


@dataclass(frozen=True)
class TickReport:
    """What one iteration of the loop did (handed to every observer)."""

    inputs: TickInput
    """What the tick consumed."""
    decision: Decision
    """What it decided."""
    sent: SendResult | None
    """Result of sending the command (None: it could not be encoded)."""
    lateness: float
    """How late the command went out, s (control clock)."""
    ticks: int
    """Ticks run so far, this one included."""
    deadline_misses: int
    """Late or skipped ticks so far."""
    internal_errors: int
    """Ticks that raised so far."""


Observer = Callable[[TickReport], None]


class RequestQueue:
    """Requests from the control port to the loop: bounded, drained per tick, lock-free.

    Callers append, the loop pops (``collections.deque``'s ``append`` and ``popleft`` are
    atomic): the loop never waits for a caller, whatever the caller is doing. The bound
    is checked before appending, so callers racing each other may overshoot it by one
    each.
    """

    def __init__(self, limit: int = MAX_QUEUED) -> None:
        """Hold at most ``limit`` requests between two ticks."""
        self._items: deque[Request] = deque()
        self._limit = limit

    def put(self, request: Request) -> bool:
        """Queue ``request``; False (nothing queued) when the queue is full."""
        if len(self._items) >= self._limit:
            return False
        self._items.append(request)
        return True

    def drain(self) -> tuple[Request, ...]:
        """Everything queued, oldest first."""
        items = self._items
        out = []
        while items:
            out.append(items.popleft())  # only the loop (or a swap from it) pops
        return tuple(out)


class ControlLoop:
    """See the module docstring.

    Args:
        controller: The tick.
        receiver: Where the snapshots come from.
        commands: Sends the velocity command.
        writer: Sends the status frame and the heartbeat.
        ticker: When to tick.
        requests: What the control port queued.
        deadline: Lateness beyond which a tick is a miss, s.
        status_period: DaemonStatus period, s (control clock).
        heartbeat_period: Heartbeat period, s.
        shutdown_timeout: When stopping, give up waiting for standstill after this long
            (control clock), s.
        extra_faults: Faults from outside the tick (the Zenoh link's), added to the
            ``DaemonStatus`` frames; called when a frame is due, must be quick.
    """

    def __init__(
        self,
        controller: Controller,
        receiver: Receiver,
        commands: CommandWriter,
        writer: FrameWriter,
        ticker: Ticker,
        requests: RequestQueue,
        *,
        deadline: float,
        status_period: float,
        heartbeat_period: float,
        codec: Codec,
        shutdown_timeout: float = 5.0,
        extra_faults: Callable[[], tuple[str, ...]] | None = None,
    ) -> None:
        self.controller = controller
        self._receiver = receiver
        self._commands = commands
        self._writer = writer
        self._ticker = ticker
        self._requests = requests
        self._deadline = deadline
        self._status_period = status_period
        self._heartbeat_period = heartbeat_period
        self._codec = codec
        self._shutdown_timeout = shutdown_timeout
        self._extra_faults = extra_faults
        self._segments = controller.config.chair.laser.segments
        self._observers: list[Observer] = []
        self._stop = threading.Event()
        self._stopping_since: float | None = None
        self.ticks = 0
        self.deadline_misses = 0
        self.internal_errors = 0
        self.encode_errors = 0
        self.last: TickReport | None = None
        self._next_status = 0.0
        self._next_heartbeat = 0.0
        self._started: float | None = None
        self._done = threading.Event()
        self._progress = threading.Condition()
        self._completed: float | None = None

    def observe(self, observer: Observer) -> None:
        """Call ``observer`` after every tick (from the loop's thread; keep it quick)."""
        self._observers.append(observer)

    def request_stop(self) -> None:
        """Begin the stop sequence (thread- and signal-safe)."""
        self._stop.set()

    @property
    def stopping(self) -> bool:
        """The stop sequence has begun."""
        return self._stop.is_set()

    @property
    def done(self) -> threading.Event:
        """Set when :meth:`run` has returned."""
        return self._done

    def wait_completed(self, due: float, timeout: float) -> bool:
        """Block until the tick due at ``due`` (or a later one) is done, or ``timeout``.

        For an in-process simulator that runs as fast as the daemon keeps up.
        """
        with self._progress:
            return self._progress.wait_for(
                lambda: (
                    self._done.is_set()
                    or (self._completed is not None and self._completed >= due - 1e-9)
                ),
                timeout,
            )

    def run(self) -> None:
        """Tick until stopped, then hold the chair and return (see the module docstring)."""
        never = threading.Event()
        try:
            while True:
                stalled = False
                if self._stop.is_set():
                    due = self._ticker.wait_next(never, STOP_CLOCK_WAIT)
                    stalled = due is None
                else:
                    due = self._ticker.wait_next(self._stop)
                if due is None:  # a stop request interrupted the wait: tick at once
                    due = self._ticker.clock()
                if self._iteration(due) or stalled:
                    break
            for _ in range(FINAL_HOLDS):
                due = self._ticker.wait_next(never, STOP_CLOCK_WAIT)
                if due is None:
                    due = self._ticker.clock()
                self._send_final_hold(due)
        finally:
            self._done.set()
            with self._progress:
                self._progress.notify_all()

    # ------------------------------------------------------------------ one tick

    def _iteration(self, due: float) -> bool:
        """One tick; True once the stop sequence may send its final frames."""
        if self._started is None:
            self._started = due
        shutdown = self._stop.is_set()
        if shutdown and self._stopping_since is None:
            self._stopping_since = due
        snapshot = self._receiver.snapshot()
        inputs = read_inputs(snapshot, due, self._segments, self._requests.drain())
        if shutdown:
            inputs = replace(inputs, shutdown=True)
        decision = self._decide(inputs)
        sent = self._send(decision.command)
        lateness = self._ticker.lateness(due)
        self.ticks += 1
        missed = self._ticker.skipped
        if lateness > self._deadline:
            self.deadline_misses += 1
        report = TickReport(
            inputs,
            decision,
            sent,
            lateness,
            self.ticks,
            self.deadline_misses + missed,
            self.internal_errors,
        )
        self.last = report
        self._periodic(due, decision)
        for observer in self._observers:
            try:
                observer(report)
            except Exception:
                log.exception("a tick observer failed")
        self._mark_completed(due)
        if not shutdown or self._stopping_since is None:
            return False
        waited = due - self._stopping_since
        return self.controller.envelope.at_standstill() or waited >= self._shutdown_timeout

    def _decide(self, inputs: TickInput) -> Decision:
        try:
            return self.controller.tick(inputs)
        except Exception:
            self.internal_errors += 1
            log.exception("control tick failed: holding the chair")
            return _hold_decision(inputs.now, Stop.INTERNAL_FAULT)

    def _send(self, command: VelocityCommand) -> SendResult | None:
        try:
            return self._commands.send(command)
        except EncodeError:
            self.encode_errors += 1
            log.exception("command could not be encoded: sending a hold")
            try:
                return self._commands.send(VelocityCommand(0.0, 0.0, command.mode, False))
            except EncodeError:  # pragma: no cover - a hold always encodes
                return None

    def _send_final_hold(self, due: float) -> None:
        decision = _hold_decision(due, Stop.SHUTDOWN)
        self._send(decision.command)
        self._send_status(decision, NodeState.STOPPING, due)
        self._mark_completed(due)

    def _mark_completed(self, due: float) -> None:
        """Tell :meth:`wait_completed` that the tick due at ``due`` is done."""
        with self._progress:
            self._completed = due
            self._progress.notify_all()

    def _periodic(self, due: float, decision: Decision) -> None:
        if due >= self._next_status - 1e-9:
            self._next_status = _next(due, self._status_period)
            self._send_status(decision, None, due)
        if due >= self._next_heartbeat - 1e-9:
            self._next_heartbeat = _next(due, self._heartbeat_period)
            state = NodeState.STOPPING if self._stop.is_set() else _node_state(decision)
            uptime = due - (self._started if self._started is not None else due)
            self._try_send(self._codec.heartbeat("Daemon", state, max(uptime, 0.0)))

    def _send_status(self, decision: Decision, state: NodeState | None, due: float) -> None:
        extra = () if self._extra_faults is None else self._extra_faults()
        self._try_send(status_frame(decision, extra))
        if state is not None:
            uptime = due - (self._started if self._started is not None else due)
            self._try_send(self._codec.heartbeat("Daemon", state, max(uptime, 0.0)))

    def _try_send(self, value: MessageValue) -> None:
        try:
            self._writer.send(value)
        except EncodeError:
            self.encode_errors += 1
            log.exception("status frame could not be encoded")


def _next(due: float, period: float) -> float:
    return (math.floor(due / period + 1e-9) + 1) * period


def _node_state(decision: Decision) -> NodeState:
    if Stop.INTERNAL_FAULT in decision.stops or Stop.BUS_FAULT in decision.stops:
        return NodeState.FAULT
    if decision.faults:
        return NodeState.DEGRADED
    return NodeState.OPERATIONAL


def _hold_decision(now: float, reason: Stop) -> Decision:
    return Decision(
        now=now,
        command=VelocityCommand(0.0, 0.0, Mode.STANDBY, False),
        stops=(reason,),
        limited_by=None,
        faults=(str(reason),),
        policy=None,
        policy_stepped=False,
        switched=False,
        target=None,
        latched=True,
        outcomes=(),
        events=(),
    )


def status_frame(decision: Decision, extra_faults: Iterable[str] = ()) -> DaemonStatus:
    """The DaemonStatus frame of a decision (and of faults from outside the tick)."""
    faults = set(decision.faults).union(extra_faults)
    stop = decision.stop_reason
    policy = decision.policy
    return DaemonStatus(
        active_policy=0 if policy is None else min(policy, 254),
        policy_active=policy is not None and decision.mode in (Mode.SHARED, Mode.AUTONOMOUS),
        mode=decision.mode,
        stop_reason=DBC_CODE[stop] if stop is not None else DbcStopReason.NONE,
        fault_bus=bool(faults & {"bus_error_warning", "bus_error_passive", "bus_off"}),
        fault_receiver=bool(faults & {"reader_error", "reader_dead"}),
        fault_e2e="e2e" in faults,
        fault_stale_input=any(f.startswith("stale_") for f in faults),
        fault_no_policy="no_policy" in faults,
        fault_zenoh="zenoh" in faults,
        fault_deadline="deadline" in faults,
        fault_battery_low=bool(faults & {"battery_low", "battery_stale"}),
        fault_speed_mismatch=bool(faults & {"speed_mismatch", "runaway"}),
    )
