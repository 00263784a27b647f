"""Faults the HIL node injects on demand: what they are, their CLI grammar, and the injector.

Every fault is a frozen dataclass with a start time and an optional duration, both in
*simulated* seconds since the start of the run (a fault without a duration lasts to the
end). The HIL node (:mod:`paretochair.sim.hil`) consults a :class:`FaultInjector` for
every frame it builds, so a fault changes exactly what a broken chair would put on the
bus:

=================  ==============================================  ====================
kind               effect on the bus                               parameters
=================  ==============================================  ====================
``drop``           the target message is not sent (a dead sensor)  ``target`` (required)
``corrupt``        the target's frames carry a bad CRC, a wrong    ``target`` (required),
                   length, or an out-of-range value (with a good   ``how=crc|length|range``
                   CRC, so only the range check catches it)        (default ``crc``)
``freeze-counter`` the target's alive counter stops advancing      ``target`` (required)
                   (every frame repeats it)
``stuck-joystick`` ``frozen``: the joystick keeps sending the      ``how=frozen|mismatch``
                   deflection and buttons it had when the fault    (default ``frozen``)
                   began, with valid counters and CRCs; ``mismatch``:
                   the redundant inverted copy disagrees with x, y
``error-frames``   SocketCAN error frames of the given class       ``class=warning|passive|bus-off``
                   (``linux/can/error.h``, as ``drivers/health.py``  (default ``passive``),
                   classifies them), repeated at ``rate``; one     ``rate`` Hz (default 10)
                   "back to error-active" frame when it ends
``flood``          high-priority junk frames (random payload) at   ``rate`` Hz (default 2000),
                   ``rate``, identifier ``id``                     ``id`` (default 0x000)
``heartbeat``      the node's heartbeats stop (``all``: every      ``node`` (default ``all``)
                   simulated node's)
``invalid-ranges`` the range frames flag segments invalid          ``segments`` e.g. ``0/2/4``
                                                                   (default: all)
``estop``          the e-stop node reports ``pressed`` (or         ``state=pressed|fault``
                   ``fault``); the motor controller brakes         (default ``pressed``)
=================  ==============================================  ====================

Grammar of a fault on the command line (``--fault``), no spaces::

    KIND@START[:DURATION][,PARAM=VALUE]...

    drop@5:2,target=Ranges        Ranges frames missing from t = 5 s to t = 7 s
    corrupt@1,target=joystick,how=range
    error-frames@3:0.5,class=bus-off
    flood@2:1,rate=4000,id=0x010
    invalid-ranges@0:10,segments=1/3
    estop@4:2

Message targets are the DBC names of the messages the node sends (case-insensitive;
``estop``, ``reset`` and ``clock`` are accepted for EStopState, EStopReset, SimClock),
nodes the DBC names of the nodes it simulates. :func:`parse_fault` turns a spec into a
fault or raises :class:`FaultSpecError` naming the spec, what is wrong and the grammar.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, ClassVar

import can
import numpy as np

from ..drivers.health import (
    CAN_ERR_BUSOFF,
    CAN_ERR_CNT,
    CAN_ERR_CRTL,
    CAN_ERR_CRTL_ACTIVE,
    CAN_ERR_CRTL_RX_PASSIVE,
    CAN_ERR_CRTL_RX_WARNING,
    CAN_ERR_CRTL_TX_PASSIVE,
    CAN_ERR_CRTL_TX_WARNING,
    CAN_ERR_RESTARTED,
)
from ..drivers.messages import EStopSwitch
from ..drivers.protocol import MAX_STANDARD_ID, MessageSpec
from .errors import SimError

log = logging.getLogger(__name__)

#: The command-line grammar, quoted in every parse error.
GRAMMAR = "KIND@START[:DURATION][,PARAM=VALUE]..."
#: Friendly names of message targets.
TARGET_ALIASES = {"estop": "EStopState", "reset": "EStopReset", "clock": "SimClock"}
#: Largest injected frame rate, frames per simulated second (flood, error frames).
MAX_RATE = 100_000.0
#: Payload length of an error frame (``CAN_ERR_DLC``).
ERROR_FRAME_DLC = 8


class FaultSpecError(SimError, ValueError):
    """A fault spec or fault value is invalid; the message names it and what is wrong."""


class Corruption(StrEnum):
    """How ``corrupt`` damages a frame."""

    CRC = "crc"
    """The E2E CRC byte is wrong."""
    LENGTH = "length"
    """One byte too few (one too many for a 1-byte message)."""
    RANGE = "range"
    """A signal carries a raw value outside its DBC range; the CRC is recomputed."""


class StuckMode(StrEnum):
    """How ``stuck-joystick`` fails."""

    FROZEN = "frozen"
    """Deflection and buttons frozen at their values when the fault began (frames valid)."""
    MISMATCH = "mismatch"
    """The redundant inverted copies of x and y disagree with x and y."""


class ErrorClass(StrEnum):
    """The controller state an ``error-frames`` fault reports."""

    WARNING = "warning"
    PASSIVE = "passive"
    BUS_OFF = "bus-off"


@dataclass(frozen=True, kw_only=True)
class Fault:
    """Base of every fault: when it is active, in simulated seconds."""

    KIND: ClassVar[str] = ""

    start: float = 0.0
    """Simulated time it begins, s (a fault injected later than this begins at once)."""
    duration: float | None = None
    """How long it lasts, s (None: to the end of the run)."""

    def __post_init__(self) -> None:
        if not _is_number(self.start) or not (math.isfinite(self.start) and self.start >= 0):
            raise FaultSpecError(f"{self.KIND}: start must be a number of seconds >= 0")
        if self.duration is not None and not (
            _is_number(self.duration) and math.isfinite(self.duration) and self.duration > 0
        ):
            raise FaultSpecError(f"{self.KIND}: duration must be a number of seconds > 0")

    @property
    def end(self) -> float:
        """Simulated time it ends, s (infinity without a duration)."""
        return math.inf if self.duration is None else self.start + self.duration

    def params(self) -> dict[str, str]:
        """The kind's parameters as the grammar writes them."""
        return {}

    def describe(self) -> str:
        """The fault in the command-line grammar (parses back to an equal fault)."""
        when = f"{self.start:g}" if self.duration is None else f"{self.start:g}:{self.duration:g}"
        extra = "".join(f",{k}={v}" for k, v in self.params().items())
        return f"{self.KIND}@{when}{extra}"


@dataclass(frozen=True, kw_only=True)
class DropFrames(Fault):
    """A sensor goes silent: its message is not sent."""

    KIND: ClassVar[str] = "drop"
    target: str
    """DBC name of the message that stops."""

    def params(self) -> dict[str, str]:
        """``target``."""
        return {"target": self.target}


@dataclass(frozen=True, kw_only=True)
class CorruptFrames(Fault):
    """Every frame of the target message is damaged."""

    KIND: ClassVar[str] = "corrupt"
    target: str
    """DBC name of the message."""
    how: Corruption = Corruption.CRC
    """The damage."""

    def params(self) -> dict[str, str]:
        """``target`` and ``how``."""
        return {"target": self.target, "how": str(self.how)}


@dataclass(frozen=True, kw_only=True)
class FreezeCounter(Fault):
    """The target's alive counter stops advancing (a sender stuck in a loop)."""

    KIND: ClassVar[str] = "freeze-counter"
    target: str
    """DBC name of an E2E-protected message."""

    def params(self) -> dict[str, str]:
        """``target``."""
        return {"target": self.target}


@dataclass(frozen=True, kw_only=True)
class StuckJoystick(Fault):
    """A stuck or internally inconsistent joystick."""

    KIND: ClassVar[str] = "stuck-joystick"
    how: StuckMode = StuckMode.FROZEN
    """Frozen deflection, or a redundant copy that disagrees."""

    def params(self) -> dict[str, str]:
        """``how``."""
        return {"how": str(self.how)}


@dataclass(frozen=True, kw_only=True)
class ErrorFrames(Fault):
    """The CAN controller reports errors (SocketCAN error frames)."""

    KIND: ClassVar[str] = "error-frames"
    error_class: ErrorClass = ErrorClass.PASSIVE
    """The state the error frames report (``class`` in the grammar)."""
    rate: float = 10.0
    """Error frames per simulated second."""

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_rate(self.KIND, self.rate)

    def params(self) -> dict[str, str]:
        """``class`` and ``rate``."""
        return {"class": str(self.error_class), "rate": f"{self.rate:g}"}


@dataclass(frozen=True, kw_only=True)
class FloodBus(Fault):
    """A babbling node: high-priority junk frames."""

    KIND: ClassVar[str] = "flood"
    rate: float = 2000.0
    """Junk frames per simulated second."""
    frame_id: int = 0x000
    """Their 11-bit identifier (``id`` in the grammar; 0 wins every arbitration)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_rate(self.KIND, self.rate)
        if (
            isinstance(self.frame_id, bool)
            or not isinstance(self.frame_id, int)
            or not 0 <= self.frame_id <= MAX_STANDARD_ID
        ):
            raise FaultSpecError(f"flood: id must be an 11-bit identifier, got {self.frame_id!r}")

    def params(self) -> dict[str, str]:
        """``rate`` and ``id``."""
        return {"rate": f"{self.rate:g}", "id": f"0x{self.frame_id:03X}"}


@dataclass(frozen=True, kw_only=True)
class StopHeartbeats(Fault):
    """A node stops sending its heartbeat."""

    KIND: ClassVar[str] = "heartbeat"
    node: str = "all"
    """DBC name of the simulated node, or ``all``."""

    def params(self) -> dict[str, str]:
        """``node``."""
        return {"node": self.node}


@dataclass(frozen=True, kw_only=True)
class InvalidRanges(Fault):
    """The range node flags segments invalid (a dirty window, a dazzled receiver)."""

    KIND: ClassVar[str] = "invalid-ranges"
    segments: tuple[int, ...] | None = None
    """Segment indices (None: every segment)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.segments is not None:
            if not self.segments or any(
                isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in self.segments
            ):
                raise FaultSpecError(
                    f"invalid-ranges: segments must be segment indices >= 0, got {self.segments!r}"
                )
            if len(set(self.segments)) != len(self.segments):
                raise FaultSpecError(f"invalid-ranges: repeated segments in {self.segments!r}")

    def params(self) -> dict[str, str]:
        """``segments``."""
        if self.segments is None:
            return {}
        return {"segments": "/".join(str(s) for s in self.segments)}


@dataclass(frozen=True, kw_only=True)
class EStopPressed(Fault):
    """The e-stop is pressed (or its node reports a fault of its own)."""

    KIND: ClassVar[str] = "estop"
    state: EStopSwitch = EStopSwitch.PRESSED
    """What the e-stop node reports: ``pressed`` or ``fault``."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.state is EStopSwitch.RELEASED:
            raise FaultSpecError("estop: state must be pressed or fault, not released")

    def params(self) -> dict[str, str]:
        """``state`` when it is not the default."""
        return {} if self.state is EStopSwitch.PRESSED else {"state": str(self.state)}


#: Every fault kind, by its grammar name.
FAULT_KINDS: Mapping[str, type[Fault]] = {
    cls.KIND: cls
    for cls in (
        DropFrames,
        CorruptFrames,
        FreezeCounter,
        StuckJoystick,
        ErrorFrames,
        FloodBus,
        StopHeartbeats,
        InvalidRanges,
        EStopPressed,
    )
}


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _check_rate(kind: str, rate: float) -> None:
    if not (_is_number(rate) and math.isfinite(rate) and 0 < rate <= MAX_RATE):
        raise FaultSpecError(f"{kind}: rate must be in (0, {MAX_RATE:g}] frames/s, got {rate!r}")


# --------------------------------------------------------------------------- targets


@dataclass(frozen=True)
class FaultTargets:
    """What faults may name: the messages and nodes the HIL node simulates."""

    messages: Mapping[str, MessageSpec]
    """The messages the node sends, by DBC name."""
    nodes: tuple[str, ...]
    """The nodes it simulates (each has a heartbeat), by DBC name."""

    def message(self, name: str, where: str) -> str:
        """The DBC name of message ``name`` (case-insensitive, aliases allowed).

        Raises:
            FaultSpecError: the node sends no such message; the error lists the valid ones.
        """
        lowered = {n.lower(): n for n in self.messages}
        found = lowered.get(TARGET_ALIASES.get(name.lower(), name).lower())
        if found is None:
            raise FaultSpecError(
                f"{where}: the simulated chair sends no message {name!r}; "
                f"targets are {', '.join(sorted(self.messages))}"
            )
        return found

    def node(self, name: str, where: str) -> str:
        """The DBC name of simulated node ``name`` (case-insensitive), or ``all``.

        Raises:
            FaultSpecError: not a simulated node; the error lists the valid ones.
        """
        if name.lower() == "all":
            return "all"
        lowered = {n.lower(): n for n in self.nodes}
        found = lowered.get(name.lower())
        if found is None:
            raise FaultSpecError(
                f"{where}: {name!r} is not a simulated node; nodes are "
                f"{', '.join(self.nodes)} or all"
            )
        return found

    def check(self, fault: Fault, where: str | None = None) -> Fault:
        """``fault`` with its names in DBC spelling, if it fits this protocol.

        Args:
            fault: The fault.
            where: How errors name it (default: its spec).

        Raises:
            FaultSpecError: it names something the node does not send or simulate, or asks
                for damage the message cannot carry.
        """
        where = f"fault {fault.describe()!r}" if where is None else where
        if isinstance(fault, DropFrames | CorruptFrames | FreezeCounter):
            name = self.message(fault.target, where)
            spec = self.messages[name]
            if isinstance(fault, FreezeCounter) and not spec.e2e:
                raise FaultSpecError(f"{where}: {name} carries no alive counter")
            if isinstance(fault, CorruptFrames):
                if fault.how is Corruption.CRC and spec.crc_byte is None:
                    raise FaultSpecError(f"{where}: {name} carries no CRC")
                if fault.how is Corruption.RANGE and out_of_range_raw(spec) is None:
                    raise FaultSpecError(
                        f"{where}: every raw value of every signal of {name} is in range"
                    )
            return dataclasses.replace(fault, target=name)
        if isinstance(fault, StopHeartbeats):
            return dataclasses.replace(fault, node=self.node(fault.node, where))
        return fault


def out_of_range_raw(spec: MessageSpec) -> tuple[str, int] | None:
    """A payload signal of ``spec`` and a raw value its bits can hold but its range refuses."""
    for sig in spec.payload_signals(min(spec.mux_values) if spec.mux_values else None):
        lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
        hi = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
        if sig.raw_max < hi:
            return sig.name, sig.raw_max + 1
        if sig.raw_min > lo:
            return sig.name, sig.raw_min - 1
    return None


# --------------------------------------------------------------------------- parsing


def _seconds(text: str, what: str, where: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise FaultSpecError(f"{where}: {what} {text!r} is not a number of seconds") from None
    if not math.isfinite(value):
        raise FaultSpecError(f"{where}: {what} must be finite, got {text!r}")
    return value


def _number(text: str, key: str, where: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise FaultSpecError(f"{where}: {key}={text!r} is not a number") from None


def _identifier(text: str, key: str, where: str) -> int:
    try:
        return int(text, 0)
    except ValueError:
        raise FaultSpecError(
            f"{where}: {key}={text!r} is not an integer (decimal or 0x hex)"
        ) from None


def _segments(text: str, key: str, where: str) -> tuple[int, ...] | None:
    if text == "all":
        return None
    try:
        return tuple(int(part) for part in text.split("/"))
    except ValueError:
        raise FaultSpecError(
            f"{where}: {key}={text!r}: expected segment indices separated by '/', or all"
        ) from None


def _choice(enum: type[StrEnum]) -> Callable[[str, str, str], Any]:
    def convert(text: str, key: str, where: str) -> Any:
        try:
            return enum(text.lower())
        except ValueError:
            raise FaultSpecError(
                f"{where}: {key}={text!r}: expected one of {', '.join(e.value for e in enum)}"
            ) from None

    return convert


def _text(text: str, key: str, where: str) -> str:
    if not text:
        raise FaultSpecError(f"{where}: {key} needs a value")
    return text


# grammar parameter -> (dataclass field, converter), per kind
_PARAMS: Mapping[str, Mapping[str, tuple[str, Callable[[str, str, str], Any]]]] = {
    "drop": {"target": ("target", _text)},
    "corrupt": {"target": ("target", _text), "how": ("how", _choice(Corruption))},
    "freeze-counter": {"target": ("target", _text)},
    "stuck-joystick": {"how": ("how", _choice(StuckMode))},
    "error-frames": {"class": ("error_class", _choice(ErrorClass)), "rate": ("rate", _number)},
    "flood": {"rate": ("rate", _number), "id": ("frame_id", _identifier)},
    "heartbeat": {"node": ("node", _text)},
    "invalid-ranges": {"segments": ("segments", _segments)},
    "estop": {"state": ("state", _choice(EStopSwitch))},
}
_REQUIRED = {"drop": ("target",), "corrupt": ("target",), "freeze-counter": ("target",)}


def parse_fault(text: str, targets: FaultTargets | None = None) -> Fault:
    """Parse one fault spec of the grammar ``KIND@START[:DURATION][,PARAM=VALUE]...``.

    Args:
        text: The spec.
        targets: What the node sends and simulates; when given, names are checked and
            put in DBC spelling (see :meth:`FaultTargets.check`).

    Raises:
        FaultSpecError: naming the spec, what is wrong, and the grammar.
    """
    where = f"fault {text!r}"
    try:
        return _parse(text.strip(), where, targets)
    except FaultSpecError as err:
        message = str(err)
        if not message.startswith(where):
            message = f"{where}: {message}"
        raise FaultSpecError(f"{message} (grammar: {GRAMMAR})") from None


def _parse(text: str, where: str, targets: FaultTargets | None) -> Fault:
    head, *params = text.split(",")
    kind, at, when = head.partition("@")
    kind = kind.strip().lower()
    if kind not in FAULT_KINDS:
        raise FaultSpecError(
            f"{where}: unknown fault kind {kind!r}; kinds are {', '.join(FAULT_KINDS)}"
        )
    if not at or not when:
        raise FaultSpecError(f"{where}: needs @START (seconds of simulated time)")
    start_text, colon, duration_text = when.partition(":")
    kwargs: dict[str, Any] = {"start": _seconds(start_text, "start", where)}
    if colon:
        kwargs["duration"] = _seconds(duration_text, "duration", where)
    known = _PARAMS[kind]
    for item in params:
        key, eq, value = item.partition("=")
        key = key.strip().lower()
        if not eq:
            raise FaultSpecError(f"{where}: parameter {item!r} is not PARAM=VALUE")
        if key not in known:
            valid = ", ".join(known) or "none"
            raise FaultSpecError(
                f"{where}: {kind} has no parameter {key!r}; its parameters are {valid}"
            )
        name, convert = known[key]
        if name in kwargs:
            raise FaultSpecError(f"{where}: parameter {key!r} given twice")
        kwargs[name] = convert(value.strip(), key, where)
    missing = [k for k in _REQUIRED.get(kind, ()) if known[k][0] not in kwargs]
    if missing:
        raise FaultSpecError(f"{where}: {kind} needs {', '.join(f'{m}=...' for m in missing)}")
    fault = FAULT_KINDS[kind](**kwargs)
    return fault if targets is None else targets.check(fault, where)


# --------------------------------------------------------------------------- injector


@dataclass(frozen=True)
class FaultRecord:
    """One injected fault as it happened."""

    fault: Fault
    """The fault."""
    started_at: float | None
    """Simulated time it began, s (None: the run ended first)."""
    ended_at: float | None
    """Simulated time it ended, s (None: still active at the end of the run)."""
    frames: int
    """Frames it suppressed, damaged or added."""

    def describe(self) -> str:
        """One line for the log and the summary."""
        if self.started_at is None:
            return f"{self.fault.describe()}: never started"
        end = "end of run" if self.ended_at is None else f"t={self.ended_at:.3f} s"
        return (
            f"{self.fault.describe()}: t={self.started_at:.3f} s -> {end}, "
            f"{self.frames} frames affected"
        )


@dataclass(eq=False)
class _Entry:
    fault: Fault
    start: float
    end: float
    started_at: float | None = None
    ended_at: float | None = None
    frames: int = 0
    owed: float = -1.0  # injected frames due (rate faults); < 0: not yet begun
    state: dict[str, Any] = field(default_factory=dict)


class FaultInjector:
    """Schedules faults in simulated time and answers the HIL node's questions about them.

    Not thread-safe: the node's own thread calls it (API calls reach it through the node's
    event queue).

    Args:
        rng: Source of the junk payloads of ``flood``.
    """

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._entries: list[_Entry] = []
        self._active: list[_Entry] = []

    def add(self, fault: Fault, now: float) -> None:
        """Schedule ``fault``; one whose start has passed begins at ``now`` for its duration."""
        start = max(fault.start, now)
        end = math.inf if fault.duration is None else start + fault.duration
        self._entries.append(_Entry(fault, start, end))

    def end(self, now: float, kind: str | None = None) -> int:
        """End the active faults (of ``kind``) now; returns how many ended."""
        ended = 0
        for entry in self._entries:
            if kind is not None and kind != entry.fault.KIND:
                continue
            if entry.ended_at is None and entry.end > now:
                entry.end = now
                ended += 1
        return ended

    def update(self, now: float) -> list[can.Message]:
        """Start and end faults at simulated time ``now``; frames that mark an end.

        Returns:
            Frames to send because a fault ended (an error-frames fault's recovery frame).
        """
        out: list[can.Message] = []
        active: list[_Entry] = []
        for entry in self._entries:
            if entry.ended_at is not None:
                continue
            if entry.started_at is None and now >= entry.start and now < entry.end:
                entry.started_at = now
                log.warning("fault %s started at t=%.3f s", entry.fault.describe(), now)
            if entry.started_at is None:
                if now >= entry.end:  # ended before it could start (end() before start)
                    entry.ended_at = now
                continue
            if now >= entry.end:
                entry.ended_at = now
                log.warning(
                    "fault %s ended at t=%.3f s (%d frames affected)",
                    entry.fault.describe(),
                    now,
                    entry.frames,
                )
                if isinstance(entry.fault, ErrorFrames):
                    out.append(recovery_frame(entry.fault.error_class))
                    entry.frames += 1
                continue
            active.append(entry)
        self._active = active
        return out

    @property
    def any_active(self) -> bool:
        """True while some fault is active."""
        return bool(self._active)

    def active(self) -> list[Fault]:
        """The faults active since the last :meth:`update`."""
        return [e.fault for e in self._active]

    def records(self) -> list[FaultRecord]:
        """Every scheduled fault and what happened to it."""
        return [FaultRecord(e.fault, e.started_at, e.ended_at, e.frames) for e in self._entries]

    # ----------------------------------------------------------------- questions

    def _find(self, predicate: Callable[[Fault], bool]) -> _Entry | None:
        for entry in self._active:
            if predicate(entry.fault):
                return entry
        return None

    def dropped(self, message: str) -> bool:
        """True if ``message`` must not be sent now (counts the frame)."""
        if not self._active:
            return False
        entry = self._find(lambda f: isinstance(f, DropFrames) and f.target == message)
        if entry is None:
            return False
        entry.frames += 1
        return True

    def heartbeat_stopped(self, node: str) -> bool:
        """True if ``node``'s heartbeat must not be sent now (counts the frame)."""
        if not self._active:
            return False
        entry = self._find(lambda f: isinstance(f, StopHeartbeats) and f.node in (node, "all"))
        if entry is None:
            return False
        entry.frames += 1
        return True

    def corruption(self, message: str) -> Corruption | None:
        """How to damage the next frame of ``message`` (counts the frame), or None."""
        if not self._active:
            return None
        entry = self._find(lambda f: isinstance(f, CorruptFrames) and f.target == message)
        if entry is None:
            return None
        entry.frames += 1
        return entry.fault.how if isinstance(entry.fault, CorruptFrames) else None

    def counter_frozen(self, message: str) -> bool:
        """True if ``message``'s alive counter must not advance (counts the frame)."""
        if not self._active:
            return False
        entry = self._find(lambda f: isinstance(f, FreezeCounter) and f.target == message)
        if entry is None:
            return False
        entry.frames += 1
        return True

    def stuck_joystick(self, current: Any) -> tuple[StuckMode, Any] | None:
        """The stuck mode and the value to send instead of ``current`` (counts the frame).

        A frozen joystick keeps the value it had when the fault first asked.
        """
        if not self._active:
            return None
        entry = self._find(lambda f: isinstance(f, StuckJoystick))
        if entry is None or not isinstance(entry.fault, StuckJoystick):
            return None
        entry.frames += 1
        value = entry.state.setdefault("frozen", current)
        return entry.fault.how, value

    def invalid_segments(self, n_segments: int) -> frozenset[int]:
        """Segments to flag invalid in the next range frame (empty: none; counts the frame)."""
        if not self._active:
            return frozenset()
        entry = self._find(lambda f: isinstance(f, InvalidRanges))
        if entry is None or not isinstance(entry.fault, InvalidRanges):
            return frozenset()
        entry.frames += 1
        chosen = entry.fault.segments
        return frozenset(range(n_segments) if chosen is None else chosen)

    def estop(self) -> EStopSwitch | None:
        """The state an active e-stop fault reports, or None."""
        if not self._active:
            return None
        entry = self._find(lambda f: isinstance(f, EStopPressed))
        if entry is None or not isinstance(entry.fault, EStopPressed):
            return None
        return entry.fault.state

    def count_estop_frame(self) -> None:
        """Count an e-stop frame an active e-stop fault made report a stop."""
        entry = self._find(lambda f: isinstance(f, EStopPressed))
        if entry is not None:
            entry.frames += 1

    def injected_frames(self, dt: float) -> list[can.Message]:
        """Frames the active flood and error-frame faults add during a step of ``dt`` s."""
        if not self._active:
            return []
        out: list[can.Message] = []
        for entry in self._active:
            fault = entry.fault
            if not isinstance(fault, FloodBus | ErrorFrames):
                continue
            if entry.owed < 0:  # the first frame goes out at once, then at the rate
                entry.owed = max(0.0, 1.0 - fault.rate * dt)
            entry.owed += fault.rate * dt
            n = math.floor(entry.owed + 1e-9)
            entry.owed -= n
            entry.frames += n
            if isinstance(fault, FloodBus):
                payloads = self._rng.integers(0, 256, size=(n, 8), dtype=np.uint8)
                out.extend(
                    can.Message(
                        arbitration_id=fault.frame_id,
                        data=bytes(p),
                        dlc=8,
                        is_extended_id=False,
                    )
                    for p in payloads
                )
            else:
                out.extend(error_frame(fault.error_class) for _ in range(n))
        return out


def error_frame(error_class: ErrorClass) -> can.Message:
    """A SocketCAN error frame reporting ``error_class`` (``linux/can/error.h``)."""
    data = bytearray(ERROR_FRAME_DLC)
    if error_class is ErrorClass.BUS_OFF:
        ident = CAN_ERR_BUSOFF | CAN_ERR_CNT
        data[6] = 255  # TX error counter past 255: bus-off
    else:
        ident = CAN_ERR_CRTL | CAN_ERR_CNT
        if error_class is ErrorClass.PASSIVE:
            data[1] = CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE
            data[6], data[7] = 128, 128
        else:
            data[1] = CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING
            data[6], data[7] = 96, 96
    return _error_message(ident, data)


def recovery_frame(error_class: ErrorClass) -> can.Message:
    """The error frame that reports the controller back to error-active after ``error_class``."""
    data = bytearray(ERROR_FRAME_DLC)
    if error_class is ErrorClass.BUS_OFF:
        return _error_message(CAN_ERR_RESTARTED, data)
    data[1] = CAN_ERR_CRTL_ACTIVE
    return _error_message(CAN_ERR_CRTL, data)


def _error_message(ident: int, data: bytearray) -> can.Message:
    return can.Message(
        arbitration_id=ident,
        data=bytes(data),
        dlc=ERROR_FRAME_DLC,
        is_error_frame=True,
        is_extended_id=False,
    )


def parse_faults(texts: Iterable[str], targets: FaultTargets | None = None) -> tuple[Fault, ...]:
    """Parse several specs (see :func:`parse_fault`)."""
    return tuple(parse_fault(t, targets) for t in texts)
