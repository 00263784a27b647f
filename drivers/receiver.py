"""The receiver: a python-can Notifier feeding a validating listener and a latest-value store.

Every frame is stamped with :func:`time.monotonic` the moment the listener gets it
(python-can's own timestamps are wall-clock and jump with NTP), validated by a
:class:`~paretochair.drivers.decoder.FrameDecoder`, and — if accepted — stored as the
latest value of its group with that stamp and a per-group sequence number. The control
loop reads everything at once with :meth:`Receiver.snapshot`, which only copies
references under a lock the listener holds for one frame at a time.

python-can 4.6's Notifier thread re-raises any exception its listeners do not handle
and then dies silently. Our listener handles them: each is counted by type and the
reader retries with a short back-off; after ``max_consecutive_errors`` failures in a
row it declares the reader dead (fault ``reader_dead``) and lets python-can end the
thread. A thread that ends for any other reason is noticed too. Either way the daemon
sees a fault — never a silent stop of data.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType, TracebackType
from typing import Any, Generic, Self, TypeVar

import can

from ._config import from_mapping
from .bus import CanBus, as_can_bus
from .codec import Codec
from .decoder import Accepted, BusErrorFrame, DecodeCounts, FrameDecoder
from .e2e import E2EConfig
from .errors import DriverConfigError
from .health import BusHealth, BusHealthTracker, DriverFault
from .messages import (
    Battery,
    DaemonStatus,
    EStopReset,
    EStopState,
    Heartbeat,
    Joystick,
    Odometry,
    RangeGroup,
    SimClock,
    VelocityCommand,
)

log = logging.getLogger(__name__)

T = TypeVar("T")

# Snapshot field of each single-valued message group.
_FIELD_OF = {
    EStopState.MESSAGE: "estop",
    EStopReset.MESSAGE: "estop_reset",
    VelocityCommand.MESSAGE: "command",
    Joystick.MESSAGE: "joystick",
    Odometry.MESSAGE: "odometry",
    Battery.MESSAGE: "battery",
    DaemonStatus.MESSAGE: "status",
    SimClock.MESSAGE: "clock",
}


@dataclass(frozen=True)
class ReceiverConfig:
    """How a receiver validates and which messages it keeps."""

    e2e: E2EConfig = field(default_factory=E2EConfig)
    """The E2E state machine's parameters."""
    messages: tuple[str, ...] | None = None
    """DBC names of the messages to keep (None: all); other frames are counted as ignored."""
    simulation: bool = False
    """Accept the simulation clock (SimClock frames are ignored otherwise)."""
    poll_timeout_s: float = 0.1
    """How long the reader thread blocks in one ``recv``: bounds the time ``close`` takes."""
    max_consecutive_errors: int = 5
    """Receive errors in a row after which the reader is declared dead."""
    error_backoff_s: float = 0.02
    """Pause after a receive error, doubled per consecutive error (so a broken bus does
    not spin a core)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.poll_timeout_s) and 0 < self.poll_timeout_s <= 5):
            raise DriverConfigError(
                f"receiver.poll_timeout_s must be in (0, 5], got {self.poll_timeout_s}"
            )
        if self.max_consecutive_errors < 1:
            raise DriverConfigError(
                f"receiver.max_consecutive_errors must be >= 1, got {self.max_consecutive_errors}"
            )
        if not (math.isfinite(self.error_backoff_s) and 0 <= self.error_backoff_s <= 1):
            raise DriverConfigError(
                f"receiver.error_backoff_s must be in [0, 1], got {self.error_backoff_s}"
            )

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "<receiver>") -> ReceiverConfig:
        """Build from a config mapping; unknown keys and wrong types are refused."""
        return from_mapping(cls, data, source)


@dataclass(frozen=True, slots=True)
class Stamped(Generic[T]):
    """The latest value of a group and when it arrived."""

    value: T
    """The decoded, validated value."""
    stamp: float
    """``time.monotonic()`` when the listener received the frame."""
    seq: int
    """Per-group sequence number, 1 for the first value; it grows by one per accepted frame."""
    frame_time: float
    """python-can's timestamp of the frame (wall clock: for logs, never for timing)."""

    def age(self, now: float) -> float:
        """Seconds since the frame arrived, for a monotonic ``now``."""
        return now - self.stamp


@dataclass(frozen=True)
class ReceiverHealth:
    """Faults and counters of a receiver."""

    faults: frozenset[DriverFault]
    """Current driver faults (bus state, reader)."""
    bus: BusHealth
    """What error frames reported."""
    reader_alive: bool
    """The Notifier thread is still receiving."""
    reader_errors: Mapping[str, int]
    """Receive errors by exception type."""
    last_reader_error: str | None
    """The last receive error, for the log."""
    observer_errors: int
    """Exceptions raised by the ``on_accept`` callback (swallowed and counted)."""
    counts: DecodeCounts
    """Accepted, rejected (by reason), lost, ignored frames."""


@dataclass(frozen=True)
class Snapshot:
    """Everything the receiver knows, at one instant (None: nothing trusted received yet)."""

    taken_at: float
    """``time.monotonic()`` when the snapshot was taken."""
    estop: Stamped[EStopState] | None
    """E-stop state."""
    estop_reset: Stamped[EStopReset] | None
    """Last e-stop reset request."""
    command: Stamped[VelocityCommand] | None
    """Last velocity command (what the motor controller / simulator applies)."""
    joystick: Stamped[Joystick] | None
    """Joystick."""
    ranges: Mapping[int, Stamped[RangeGroup]]
    """Range segments by segment group."""
    odometry: Stamped[Odometry] | None
    """Measured speed."""
    battery: Stamped[Battery] | None
    """Battery."""
    heartbeats: Mapping[str, Stamped[Heartbeat]]
    """Heartbeats by node name (the DBC sender of each heartbeat message)."""
    status: Stamped[DaemonStatus] | None
    """Daemon status (for displays and the simulator)."""
    clock: Stamped[SimClock] | None
    """Simulation clock (only with ``simulation``)."""
    health: ReceiverHealth
    """Faults and counters."""
    accepted_total: int
    """Accepted frames over all groups (a cheap "anything new?" test)."""


AcceptCallback = Callable[[str, Stamped[Any]], None]


class Receiver:
    """Receives, validates and stores the chair's frames from a python-can bus.

    Use as a context manager; :meth:`close` is idempotent and does not close the bus
    (whoever opened the bus closes it).
    """

    def __init__(
        self,
        bus: CanBus | can.BusABC,
        config: ReceiverConfig | None = None,
        codec: Codec | None = None,
        on_accept: AcceptCallback | None = None,
        clock: Callable[[], float] = time.monotonic,
        listeners: Iterable[can.Listener] = (),
    ) -> None:
        """Start receiving from ``bus``.

        Args:
            bus: A python-can bus, or a :class:`~paretochair.drivers.bus.CanBus`.
            config: Validation and reader settings.
            codec: The protocol's codec (default: the shipped DBC).
            on_accept: Called in the reader thread with (message name, stamped value) for
                every accepted frame; must be quick; its exceptions are counted, not raised.
            clock: The monotonic clock that stamps frames (tests may pass their own; a
                simulator passes its simulation clock, so ages and E2E time-outs are
                measured in simulated time).
            listeners: Further python-can listeners the same Notifier thread feeds every
                received frame (e.g. a log writer). They must handle their own errors:
                an exception from one counts as a receive error of this receiver.

        Raises:
            DriverConfigError: a bad message name or E2E setting, or the bus already has
                an active receiver.
        """
        self.config = config if config is not None else ReceiverConfig()
        self._decoder = FrameDecoder(
            codec, self.config.e2e, self.config.messages, self.config.simulation
        )
        self.codec = self._decoder.codec
        self._heartbeat_node = {
            name: spec.senders[0]
            for name, spec in self.codec.protocol.messages.items()
            if self.codec.bindings[name].value_type is Heartbeat
        }
        unplaced = sorted(
            name
            for name in self._decoder.consumed
            if name not in _FIELD_OF
            and name not in self._heartbeat_node
            and self.codec.bindings[name].value_type is not RangeGroup
        )
        if unplaced:
            raise DriverConfigError(f"the receiver has no snapshot field for {unplaced}")
        self._clock = clock
        self._on_accept = on_accept
        self._cond = threading.Condition(threading.Lock())
        self._latest: dict[str, Stamped[Any]] = {}
        self._ranges: dict[int, Stamped[RangeGroup]] = {}
        self._heartbeats: dict[str, Stamped[Heartbeat]] = {}
        self._seq: Counter[str] = Counter()
        self._accepted_total = 0
        self._bus_health = BusHealthTracker()
        self._reader_errors: Counter[str] = Counter()
        self._last_error: str | None = None
        self._consecutive_errors = 0
        self._observer_errors = 0
        self._dead = False
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()
        self._closed = False
        raw_bus = as_can_bus(bus)
        self._listener = _Listener(self)
        try:
            self._notifier = can.Notifier(
                raw_bus, [self._listener, *listeners], timeout=self.config.poll_timeout_s
            )
        except ValueError as err:  # python-can: the bus already feeds an active Notifier
            raise DriverConfigError(f"cannot receive from {raw_bus.channel_info}: {err}") from err

    # ----------------------------------------------------------------- reading

    def snapshot(self) -> Snapshot:
        """Everything received so far; copies references under a briefly held lock."""
        with self._cond:
            return self._snapshot_locked()

    def wait_for(self, predicate: Callable[[Snapshot], bool], timeout: float) -> Snapshot | None:
        """Block until ``predicate(snapshot)`` holds (checked after every frame).

        Returns:
            The snapshot that satisfied the predicate, or None after ``timeout`` seconds.
        """
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                snap = self._snapshot_locked()
                if predicate(snap):
                    return snap
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)

    def _snapshot_locked(self) -> Snapshot:
        latest = self._latest
        return Snapshot(
            taken_at=self._clock(),
            estop=latest.get("estop"),
            estop_reset=latest.get("estop_reset"),
            command=latest.get("command"),
            joystick=latest.get("joystick"),
            ranges=MappingProxyType(dict(self._ranges)),
            odometry=latest.get("odometry"),
            battery=latest.get("battery"),
            heartbeats=MappingProxyType(dict(self._heartbeats)),
            status=latest.get("status"),
            clock=latest.get("clock"),
            health=self._health_locked(),
            accepted_total=self._accepted_total,
        )

    def _health_locked(self) -> ReceiverHealth:
        bus = self._bus_health.snapshot()
        faults: set[DriverFault] = set()
        if bus.fault is not None:
            faults.add(bus.fault)
        alive = self._reader_alive_locked()
        if not alive:
            faults.add(DriverFault.READER_DEAD)
        if self._consecutive_errors:
            faults.add(DriverFault.READER_ERROR)
        return ReceiverHealth(
            faults=frozenset(faults),
            bus=bus,
            reader_alive=alive,
            reader_errors=MappingProxyType(dict(self._reader_errors)),
            last_reader_error=self._last_error,
            observer_errors=self._observer_errors,
            counts=self._decoder.counts(),
        )

    def _reader_alive_locked(self) -> bool:
        if self._dead or self._closed:
            return False
        thread = self._thread
        return thread is None or thread.is_alive()

    # ----------------------------------------------------------------- listener side

    def _on_frame(self, msg: can.Message) -> None:
        now = self._clock()
        self._thread = threading.current_thread()
        accepted: tuple[str, Stamped[Any]] | None = None
        with self._cond:
            self._consecutive_errors = 0
            outcome = self._decoder.feed(msg, now)
            if isinstance(outcome, Accepted):
                accepted = self._store_locked(outcome, now, msg.timestamp)
            elif isinstance(outcome, BusErrorFrame):
                self._bus_health.feed(outcome.info, now)
            self._cond.notify_all()
        if accepted is not None and self._on_accept is not None:
            try:
                self._on_accept(*accepted)
            except Exception:
                log.exception("on_accept callback failed")
                with self._cond:
                    self._observer_errors += 1

    def _store_locked(
        self, outcome: Accepted, now: float, frame_time: float
    ) -> tuple[str, Stamped[Any]]:
        name = outcome.message
        value = outcome.value
        key = f"{name}/{value.group}" if type(value) is RangeGroup else name
        self._seq[key] += 1
        self._accepted_total += 1
        stamped: Stamped[Any] = Stamped(value, now, self._seq[key], frame_time)
        if type(value) is RangeGroup:
            self._ranges[value.group] = stamped
        elif type(value) is Heartbeat:
            self._heartbeats[self._heartbeat_node[name]] = stamped
        else:
            self._latest[_FIELD_OF[name]] = stamped
        return name, stamped

    def _on_reader_error(self, exc: Exception) -> bool:
        """Account for a receive error; False once the reader should give up."""
        self._thread = threading.current_thread()
        with self._cond:
            self._reader_errors[type(exc).__name__] += 1
            self._last_error = f"{type(exc).__name__}: {exc}"
            self._consecutive_errors += 1
            n = self._consecutive_errors
            give_up = self._closed or n >= self.config.max_consecutive_errors
            if give_up:
                self._dead = True
            self._cond.notify_all()
        if give_up:
            log.error("CAN reader gives up after %d consecutive errors: %s", n, exc)
            return False
        log.warning("CAN receive error %d/%d: %s", n, self.config.max_consecutive_errors, exc)
        self._stopping.wait(self.config.error_backoff_s * 2 ** (n - 1))
        return True

    # ----------------------------------------------------------------- lifetime

    def close(self) -> None:
        """Stop the reader thread (idempotent; the bus stays open)."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
        self._stopping.set()
        self._notifier.stop(timeout=self.config.poll_timeout_s + 2.0)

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


class _Listener(can.Listener):
    """python-can listener that forwards to the receiver and handles its own errors."""

    def __init__(self, receiver: Receiver) -> None:
        self._receiver = receiver

    def on_message_received(self, msg: can.Message) -> None:
        self._receiver._on_frame(msg)

    def on_error(self, exc: Exception) -> None:
        # python-can's Notifier treats NotImplementedError from on_error as "not
        # handled": it then re-raises ``exc`` and its thread ends. That is what we want
        # once the receiver has declared the reader dead (already a fault).
        if not self._receiver._on_reader_error(exc):
            raise NotImplementedError

    def stop(self) -> None:
        """Nothing to flush."""


def stamped_values(snapshot: Snapshot) -> Iterable[tuple[str, Stamped[Any]]]:
    """Every stored (group name, stamped value) of a snapshot, for logging and displays."""
    for name, attr in _FIELD_OF.items():
        value = getattr(snapshot, attr)
        if value is not None:
            yield name, value
    for group, value in sorted(snapshot.ranges.items()):
        yield f"{RangeGroup.MESSAGE}/{group}", value
    for node, value in sorted(snapshot.heartbeats.items()):
        yield f"{Heartbeat.MESSAGE_PREFIX}{node}", value
