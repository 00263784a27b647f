"""Frame validation: every received frame becomes exactly one outcome, counted by reason.

The checks, in order (the first failure decides the reason):

1. error frame -> :class:`BusErrorFrame` (bus health, not data);
2. remote, extended-ID or CAN FD frame -> ``not_classic`` (the protocol has none);
3. identifier not in the DBC -> ``unknown_id``;
4. message not consumed by this receiver (or SimClock outside simulation) -> :class:`Ignored`;
5. length differs from the DBC -> ``wrong_length``;
6. E2E CRC mismatch -> ``bad_crc``;
7. a signal outside its DBC range, a value with no name in its value table or a
   multiplexer value that selects no signals -> ``out_of_range``;
8. a redundant inverted copy that does not match -> ``redundancy_mismatch``;
9. the E2E state machine (:mod:`paretochair.drivers.e2e`): ``repeated_counter``,
   ``wrong_sequence``, or ``unsynced`` while the message is not yet trusted.

Only a frame that passes all of them is :class:`Accepted` and reaches the daemon. A
decoding bug is caught and counted as ``internal_error``: :meth:`FrameDecoder.feed`
never raises.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from enum import StrEnum
from types import MappingProxyType
from typing import Any

import can
import cantools.database

from .codec import Codec
from .e2e import CounterStatus, E2EConfig, E2EMonitor, E2EState, e2e_crc
from .errors import DriverConfigError
from .health import ErrorFrameInfo, classify_error_frame
from .messages import SimClock
from .protocol import COUNTER_SIGNAL, MessageSpec, SignalSpec


class RejectReason(StrEnum):
    """Why a frame was rejected (see the module docstring for the order of checks)."""

    NOT_CLASSIC = "not_classic"
    UNKNOWN_ID = "unknown_id"
    WRONG_LENGTH = "wrong_length"
    BAD_CRC = "bad_crc"
    OUT_OF_RANGE = "out_of_range"
    REDUNDANCY_MISMATCH = "redundancy_mismatch"
    REPEATED_COUNTER = "repeated_counter"
    WRONG_SEQUENCE = "wrong_sequence"
    UNSYNCED = "unsynced"
    INTERNAL_ERROR = "internal_error"


@dataclass(frozen=True, slots=True)
class Accepted:
    """A valid, trusted frame."""

    message: str
    """DBC message name."""
    value: Any
    """The typed value (see :mod:`paretochair.drivers.messages`)."""
    counter: int | None
    """Its alive counter (E2E messages)."""
    lost: int
    """Frames of this message lost just before it (counter gap)."""


@dataclass(frozen=True, slots=True)
class Rejected:
    """A frame that must not be used."""

    message: str
    """DBC message name, or the identifier (``0x123``) of an unknown frame."""
    reason: RejectReason
    """Why."""
    detail: str
    """Human-readable specifics (the offending signal and value, ...)."""


@dataclass(frozen=True, slots=True)
class Ignored:
    """A valid-looking frame this receiver does not consume."""

    message: str
    """DBC message name."""


@dataclass(frozen=True, slots=True)
class BusErrorFrame:
    """An error frame (bus health)."""

    info: ErrorFrameInfo
    """What the error frame reports."""


Outcome = Accepted | Rejected | Ignored | BusErrorFrame


@dataclass(frozen=True)
class DecodeCounts:
    """Immutable copy of a decoder's counters."""

    frames: int
    """Frames fed, of every kind."""
    accepted: Mapping[str, int]
    """Accepted frames per message."""
    rejected: Mapping[tuple[str, RejectReason], int]
    """Rejected frames per (message or identifier, reason)."""
    lost: Mapping[str, int]
    """Frames found missing from counter gaps, per message."""
    timeouts: Mapping[str, int]
    """Gaps longer than the E2E time-out, per message."""
    ignored: Mapping[str, int]
    """Frames of messages not consumed, per message."""
    error_frames: int
    """Error frames."""
    e2e_states: Mapping[str, E2EState]
    """Current E2E state of every protected message consumed."""

    def rejects_by_reason(self) -> dict[RejectReason, int]:
        """Rejected frames summed per reason."""
        out: Counter[RejectReason] = Counter()
        for (_, reason), n in self.rejected.items():
            out[reason] += n
        return dict(out)

    @property
    def total_rejected(self) -> int:
        """All rejected frames."""
        return sum(self.rejected.values())

    @property
    def total_accepted(self) -> int:
        """All accepted frames."""
        return sum(self.accepted.values())

    @property
    def total_ignored(self) -> int:
        """All ignored frames."""
        return sum(self.ignored.values())


class FrameDecoder:
    """Validates and decodes frames; keeps the E2E state and the counters.

    Not thread-safe: one thread feeds it (the receiver's listener holds its lock).
    """

    def __init__(
        self,
        codec: Codec | None = None,
        e2e: E2EConfig | None = None,
        messages: Iterable[str] | None = None,
        simulation: bool = False,
    ) -> None:
        """Create a decoder.

        Args:
            codec: The protocol's codec (default: the shipped DBC).
            e2e: E2E state-machine parameters.
            messages: Names of the messages to consume (default: all); others are ignored.
            simulation: Consume the simulation clock (ignored otherwise).

        Raises:
            DriverConfigError: an unknown message name, or E2E parameters that do not fit
                a message's period.
        """
        self.codec = codec if codec is not None else Codec()
        protocol = self.codec.protocol
        self.e2e_config = e2e if e2e is not None else E2EConfig()
        names = set(protocol.messages) if messages is None else set(messages)
        unknown = sorted(names - set(protocol.messages))
        if unknown:
            raise DriverConfigError(
                f"unknown message(s) {unknown}; messages are {sorted(protocol.messages)}"
            )
        if not simulation:
            names.discard(SimClock.MESSAGE)
        self.consumed = frozenset(names)
        self._monitors: dict[str, E2EMonitor] = {
            name: E2EMonitor(name, self.e2e_config, protocol.messages[name].cycle_time)
            for name in sorted(names)
            if protocol.messages[name].e2e
        }
        # Precomputed per identifier: spec, checked signals, redundant pairs, binding.
        self._plan: dict[int, _Plan] = {}
        for spec in protocol.messages.values():
            self._plan[spec.frame_id] = _Plan(
                spec=spec,
                consumed=spec.name in names,
                checked=spec.checked_signals,
                pairs=tuple((c.name, o.name, c.mask) for c, o in spec.redundant_pairs()),
                binding=self.codec.bindings[spec.name],
                monitor=self._monitors.get(spec.name),
            )
        self.frames = 0
        self.error_frames = 0
        self.accepted: Counter[str] = Counter()
        self.rejected: Counter[tuple[str, RejectReason]] = Counter()
        self.ignored: Counter[str] = Counter()

    def feed(self, msg: can.Message, now: float) -> Outcome:
        """Classify one frame received at monotonic time ``now`` (never raises)."""
        self.frames += 1
        try:
            outcome = self._classify(msg, now)
        except Exception as err:  # a decoder bug must cost a frame, never the reader
            label = _label(msg)
            outcome = Rejected(label, RejectReason.INTERNAL_ERROR, f"{type(err).__name__}: {err}")
        if type(outcome) is Accepted:
            self.accepted[outcome.message] += 1
        elif type(outcome) is Rejected:
            self.rejected[(outcome.message, outcome.reason)] += 1
        elif type(outcome) is Ignored:
            self.ignored[outcome.message] += 1
        else:
            self.error_frames += 1
        return outcome

    def _classify(self, msg: can.Message, now: float) -> Outcome:
        if msg.is_error_frame:
            return BusErrorFrame(classify_error_frame(msg))
        if msg.is_remote_frame or msg.is_extended_id or msg.is_fd:
            kind = (
                "remote" if msg.is_remote_frame else "extended-ID" if msg.is_extended_id else "FD"
            )
            return Rejected(_label(msg), RejectReason.NOT_CLASSIC, f"{kind} frame")
        plan = self._plan.get(msg.arbitration_id)
        if plan is None:
            return Rejected(_label(msg), RejectReason.UNKNOWN_ID, "identifier not in the DBC")
        spec = plan.spec
        if not plan.consumed:
            return Ignored(spec.name)
        data = msg.data
        if len(data) != spec.length or msg.dlc != spec.length:
            return Rejected(
                spec.name,
                RejectReason.WRONG_LENGTH,
                f"{len(data)} bytes, expected {spec.length}",
            )
        if spec.crc_byte is not None:
            want = e2e_crc(spec.frame_id, data, spec.crc_byte)
            if data[spec.crc_byte] != want:
                return Rejected(
                    spec.name,
                    RejectReason.BAD_CRC,
                    f"crc 0x{data[spec.crc_byte]:02X}, computed 0x{want:02X}",
                )
        try:
            raw = self.codec.protocol.decode_raw(spec, data)
        except cantools.database.DecodeError as err:
            # cantools refuses a multiplexer value that selects no signals.
            return Rejected(spec.name, RejectReason.OUT_OF_RANGE, str(err))
        bad = _range_violation(spec, plan.checked, raw)
        if bad is not None:
            return Rejected(spec.name, RejectReason.OUT_OF_RANGE, bad)
        for copy, original, mask in plan.pairs:
            if raw[copy] & mask != ~raw[original] & mask:
                return Rejected(
                    spec.name,
                    RejectReason.REDUNDANCY_MISMATCH,
                    f"{copy}={raw[copy]} is not the complement of {original}={raw[original]}",
                )
        counter: int | None = None
        lost = 0
        monitor = plan.monitor
        if monitor is not None:
            counter = raw[COUNTER_SIGNAL]
            status, lost = monitor.check(counter, now)
            if status is not CounterStatus.TRUSTED:
                return Rejected(spec.name, _COUNTER_REASON[status], f"counter {counter}")
        return Accepted(spec.name, plan.binding.decode(raw), counter, lost)

    def counts(self) -> DecodeCounts:
        """An immutable copy of the counters."""
        monitors = self._monitors.values()
        return DecodeCounts(
            frames=self.frames,
            accepted=MappingProxyType(dict(self.accepted)),
            rejected=MappingProxyType(dict(self.rejected)),
            lost=MappingProxyType({m.name: m.lost for m in monitors if m.lost}),
            timeouts=MappingProxyType({m.name: m.timeouts for m in monitors if m.timeouts}),
            ignored=MappingProxyType(dict(self.ignored)),
            error_frames=self.error_frames,
            e2e_states=MappingProxyType({m.name: m.state for m in monitors}),
        )


@dataclass(frozen=True, slots=True)
class _Plan:
    spec: MessageSpec
    consumed: bool
    checked: tuple[SignalSpec, ...]
    pairs: tuple[tuple[str, str, int], ...]
    binding: Any
    monitor: E2EMonitor | None


_COUNTER_REASON = {
    CounterStatus.UNTRUSTED: RejectReason.UNSYNCED,
    CounterStatus.REPEATED: RejectReason.REPEATED_COUNTER,
    CounterStatus.WRONG_SEQUENCE: RejectReason.WRONG_SEQUENCE,
}


def _range_violation(
    spec: MessageSpec, checked: tuple[SignalSpec, ...], raw: Mapping[str, int]
) -> str | None:
    if spec.multiplexer is not None and raw.get(spec.multiplexer) not in spec.mux_values:
        return f"{spec.multiplexer}={raw.get(spec.multiplexer)} selects no signals"
    for sig in checked:
        value = raw.get(sig.name)
        if value is None:
            continue  # a multiplexed signal of another group
        if not sig.raw_in_range(value):
            return f"{sig.name} raw {value} outside [{sig.raw_min}, {sig.raw_max}]"
    return None


def _label(msg: can.Message) -> str:
    width = 8 if msg.is_extended_id else 3
    return f"0x{msg.arbitration_id:0{width}X}"
