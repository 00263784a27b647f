"""End-to-end protection: AUTOSAR E2E Profile 1 (variant 1A), and the supervision window.

**CRC and counter** are AUTOSAR E2E Profile 1's, bit-exact, with the Data ID mode BOTH
(variant 1A): CRC-8 with the SAE J1850 polynomial 0x1D, start value 0x00, no final XOR,
not reflected — what Profile 1's chained ``Crc_CalculateCRC8`` calls amount to (the
library's own start value 0xFF and final XOR 0xFF cancel between the calls) — over the
16-bit Data ID (here the 11-bit frame identifier: low byte, then high byte) followed by
every payload byte except the CRC byte. The counter has four bits and counts 0..14,
wrapping 14 -> 0 (15 is invalid). The lookup table comes from the ``crc`` library's
definition of the polynomial, and the tests check the published examples of AUTOSAR
PRS_E2EProtocol (Data ID 0x123, eight zero bytes: counter 0 -> CRC 0xCC, 1 -> 0x91).

**Receiver** (one :class:`E2EMonitor` per message), as AUTOSAR's ``E2E_P01Check`` followed
by the E2E state machine ``E2E_SM``. Content checks come first (length, CRC, ranges,
redundant copies, cross-signal rules, must-advance signals, MAC): a frame that fails one
is an ``ERROR`` result and never moves the counter reference. A frame that passes gets a
sequence result from ``delta = (counter - reference) mod 15``:

=========================  ==========================================================
condition                  result
=========================  ==========================================================
no reference yet           ``OK`` (the reference is taken)
``delta == 0``             ``REPEATED``: the reference and its time are kept — a frozen
                           counter never re-seeds it, not even after a time-out
after a time-out           ``OK``: the reference is re-seeded, supervision restarts
``delta == 1``             ``OK``
``2 <= delta <= max``      ``OK_SOME_LOST``: ``delta - 1`` frames counted lost, kept
``delta > max_delta``      ``WRONG_SEQUENCE``: rejected, the reference re-seeded
=========================  ==========================================================

A gap longer than the time-out (``timeout_cycles`` periods, at least ``min_timeout_s``)
since the last ``OK`` result is a time-out: the state falls back to ``NO_DATA`` and the
window is cleared (the counter cannot tell how many frames a long gap swallowed: 15
lost frames bring it back to the same value).

**Supervision window.** The last ``window_size`` results are kept; ``OK`` and
``OK_SOME_LOST`` count as *ok*, ``REPEATED``, ``WRONG_SEQUENCE`` and ``ERROR`` as *bad*:

- ``NO_DATA`` -> ``SYNCING`` (AUTOSAR's INIT) on the first ok result;
- ``SYNCING`` -> ``VALID`` when ok >= ``resync_frames`` and bad <= ``max_bad_init``;
  -> ``INVALID`` when bad > ``max_bad_init``;
- ``VALID`` stays while ok >= ``min_ok_valid`` and bad <= ``max_bad_valid``, else ``INVALID``;
- ``INVALID`` -> ``VALID`` when ok >= ``min_ok_invalid`` and bad <= ``max_bad_invalid``.

A frame is delivered only when its own result is ok and the state after it is ``VALID``.
So one lost frame costs nothing (Profile 1's OKSOMELOST), one bad frame costs only
itself, and only repeats, jumps, errors and time-outs cost trust.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from types import MappingProxyType
from typing import Self

import crc
from pydantic import Field, model_validator

from .config import DriverConfig
from .errors import DriverConfigError
from .protocol import COUNTER_MAX

#: The polynomial's definition (the ``crc`` library's catalogue entry for SAE J1850).
CRC8_SAE_J1850 = crc.Crc8.SAEJ1850.value
#: Published check value of the catalogue's CRC-8 SAE J1850 (start 0xFF, XOR 0xFF).
CRC8_SAE_J1850_CHECK = 0x4B
#: AUTOSAR E2E Profile 1's CRC: the SAE J1850 polynomial, start value 0, no final XOR.
CRC8_P01 = crc.Configuration(
    width=CRC8_SAE_J1850.width,
    polynomial=CRC8_SAE_J1850.polynomial,
    init_value=0x00,
    final_xor_value=0x00,
    reverse_input=False,
    reverse_output=False,
)
#: Counter modulus (Profile 1: values 0..14).
COUNTER_MODULUS = COUNTER_MAX + 1
# 15 lost frames make a repeat, 16 look like none lost: the time-out must fire well
# before, with a margin for frames the receiver itself stamps late.
_MAX_TIMEOUT_CYCLES = 12.0


def _make_table() -> tuple[int, ...]:
    # The byte-wise table of the polynomial, from the crc library (defined in one place).
    bare = crc.Calculator(CRC8_P01)
    return tuple(bare.checksum(bytes([i])) for i in range(256))


_TABLE = _make_table()


def crc8(data: bytes | bytearray) -> int:
    """Profile 1's CRC-8 of ``data`` (table-driven; equals ``crc.Calculator(CRC8_P01)``)."""
    reg = 0
    table = _TABLE
    for byte in data:
        reg = table[reg ^ byte]
    return reg


def e2e_crc(data_id: int, payload: bytes | bytearray, crc_byte: int) -> int:
    """The E2E Profile 1 CRC of a frame: over the Data ID (low, high byte) and the payload.

    Args:
        data_id: The frame identifier (11 bits; a 16-bit Data ID in Profile 1).
        payload: The whole frame payload; the byte at ``crc_byte`` is skipped.
        crc_byte: Index of the CRC byte in ``payload``.
    """
    table = _TABLE
    reg = table[data_id & 0xFF]
    reg = table[reg ^ ((data_id >> 8) & 0xFF)]
    for i, byte in enumerate(payload):
        if i != crc_byte:
            reg = table[reg ^ byte]
    return reg


class E2EConfig(DriverConfig):
    """Parameters of the receiver's E2E check and supervision window (every message)."""

    max_delta: int = Field(default=3, ge=1, le=COUNTER_MODULUS - 2)
    """Largest counter step kept (``max_delta - 1`` lost frames); larger is a jump."""
    resync_frames: int = Field(default=2, ge=1, le=64)
    """Ok results in the window needed to leave ``SYNCING`` for ``VALID`` (after start-up
    or a time-out; AUTOSAR's MinOkStateInit)."""
    timeout_cycles: float | None = Field(default=5.0, gt=1)
    """A gap longer than this many nominal periods without an ok frame is a time-out, and
    a value older than that is stale (None: off, for simulations on the monotonic clock
    that may run slower than real time; never on a chair)."""
    min_timeout_s: float = Field(default=0.1, ge=0)
    """Floor of the time-out, so scheduling jitter of fast messages is not a loss."""
    window_size: int = Field(default=8, ge=1, le=64)
    """Results kept in the supervision window (AUTOSAR's WindowSize)."""
    max_bad_init: int = Field(default=1, ge=0)
    """Bad results allowed in the window while syncing; more make the message invalid."""
    min_ok_valid: int = Field(default=1, ge=1)
    """Ok results the window must hold for a valid message to stay valid."""
    max_bad_valid: int = Field(default=1, ge=0)
    """Bad results a valid message may have in its window before it becomes invalid."""
    min_ok_invalid: int = Field(default=4, ge=1)
    """Ok results an invalid message needs in its window to become valid again."""
    max_bad_invalid: int = Field(default=0, ge=0)
    """Bad results an invalid message may still have in its window to become valid."""

    @model_validator(mode="after")
    def _thresholds_fit_the_window(self) -> Self:
        size = self.window_size
        for name in ("resync_frames", "min_ok_valid", "min_ok_invalid"):
            if getattr(self, name) > size:
                raise ValueError(f"{name} must be <= window_size ({size})")
        for name in ("max_bad_init", "max_bad_valid", "max_bad_invalid"):
            if getattr(self, name) >= size:
                raise ValueError(f"{name} must be < window_size ({size})")
        if self.max_bad_invalid > self.max_bad_valid or self.min_ok_invalid < self.min_ok_valid:
            raise ValueError(
                "leaving INVALID must not be easier than staying VALID: need "
                "max_bad_invalid <= max_bad_valid and min_ok_invalid >= min_ok_valid"
            )
        return self

    def timeout_for(self, name: str, cycle_time: float) -> float | None:
        """Time-out of a message with nominal period ``cycle_time`` (s), or None.

        Raises:
            DriverConfigError: the time-out would let a counter wrap go unnoticed.
        """
        if self.timeout_cycles is None:
            return None
        timeout = max(self.timeout_cycles * cycle_time, self.min_timeout_s)
        if timeout > _MAX_TIMEOUT_CYCLES * cycle_time:
            raise DriverConfigError(
                f"e2e: the gap time-out of {name} ({timeout * 1e3:.0f} ms) exceeds "
                f"{_MAX_TIMEOUT_CYCLES:g} periods of {cycle_time * 1e3:.0f} ms: 15 lost frames "
                "would wrap the counter unnoticed; lower timeout_cycles or min_timeout_s"
            )
        return timeout


class E2EState(StrEnum):
    """State of one message's supervision (AUTOSAR's E2E_SM states)."""

    NO_DATA = "no_data"
    """Nothing received yet, or nothing ok since a time-out."""
    SYNCING = "syncing"
    """AUTOSAR's INIT: receiving, but not yet enough ok results: data not trusted."""
    VALID = "valid"
    """Trusted: ok frames are delivered."""
    INVALID = "invalid"
    """Too many bad results in the window: nothing is delivered until it recovers."""


class CheckResult(StrEnum):
    """What the checks made of one frame: the entries of the supervision window."""

    OK = "ok"
    """In sequence (or the first / a re-seeding frame)."""
    OK_SOME_LOST = "ok_some_lost"
    """In sequence with up to ``max_delta - 1`` frames lost before it: kept."""
    REPEATED = "repeated"
    """The counter (freshness value) of the last ok frame again."""
    WRONG_SEQUENCE = "wrong_sequence"
    """A counter jump larger than ``max_delta``."""
    ERROR = "error"
    """A content error: length, CRC, range, redundancy, cross-signal, must-advance, MAC."""


#: Results that count as ok in the window.
OK_RESULTS = frozenset({CheckResult.OK, CheckResult.OK_SOME_LOST})


class CounterStatus(StrEnum):
    """What the supervision made of one frame that passed the content checks."""

    TRUSTED = "trusted"
    """Deliver the frame."""
    UNTRUSTED = "untrusted"
    """In sequence, but the message is not valid (syncing or invalid): withhold it."""
    REPEATED = "repeated"
    """Same counter as the last ok frame: reject."""
    WRONG_SEQUENCE = "wrong_sequence"
    """Counter jumped by more than ``max_delta``: reject."""


@dataclass(frozen=True)
class WindowCounts:
    """Results in a supervision window, by kind."""

    ok: int
    """``OK`` and ``OK_SOME_LOST`` results."""
    repeated: int
    """``REPEATED`` results."""
    wrong_sequence: int
    """``WRONG_SEQUENCE`` results."""
    error: int
    """``ERROR`` results."""

    @property
    def bad(self) -> int:
        """Every result that costs trust."""
        return self.repeated + self.wrong_sequence + self.error


@dataclass(frozen=True)
class SupervisionStatus:
    """One message's supervision, as of a read time (for the daemon's status)."""

    message: str
    """DBC message name."""
    state: E2EState
    """State after the last frame."""
    window: WindowCounts
    """Results in the current window."""
    window_size: int
    """Capacity of the window."""
    results: Mapping[CheckResult, int]
    """Every result since start, by kind."""
    lost: int
    """Frames found missing from counter gaps since start."""
    timeouts: int
    """Time-outs since start (gaps detected when the next frame came)."""
    last_ok: float | None
    """Receive time of the last ok frame (None: none yet)."""
    timeout: float | None
    """The message's time-out, s (None: time-outs off)."""
    timed_out: bool
    """At the read time, the last ok frame is older than the time-out (or there is none)."""

    @property
    def trusted(self) -> bool:
        """The message is valid and was heard from within its time-out."""
        return self.state is E2EState.VALID and not self.timed_out


class E2EMonitor:
    """The sequence check and supervision window of one message (see the module doc)."""

    __slots__ = (
        "_bad",
        "_cached",
        "_cfg",
        "_in_window",
        "_ok",
        "_reference",
        "_window",
        "last_ok",
        "lost",
        "name",
        "results",
        "state",
        "timeout",
        "timeouts",
    )

    def __init__(self, name: str, config: E2EConfig, cycle_time: float) -> None:
        """Create the monitor of message ``name`` with nominal period ``cycle_time`` (s)."""
        self.name = name
        self._cfg = config
        self.timeout = config.timeout_for(name, cycle_time)
        self.state = E2EState.NO_DATA
        self._reference: int | None = None
        self.last_ok: float | None = None
        self._window: deque[CheckResult] = deque()
        # the window's results by kind, kept as the window changes (read every tick)
        self._in_window: dict[CheckResult, int] = dict.fromkeys(CheckResult, 0)
        self._ok = 0
        self._bad = 0
        self.lost = 0
        self.timeouts = 0
        self.results: Counter[CheckResult] = Counter()
        # the last status read, while nothing changed since (None: changed)
        self._cached: SupervisionStatus | None = None

    # ------------------------------------------------------------------ E2E profile

    def sequence(self, counter: int, now: float) -> tuple[CheckResult, int]:
        """Profile 1's sequence check of a frame that passed the content checks.

        Returns:
            The result and the number of frames it reveals as lost.
        """
        self.expire(now)
        reference = self._reference
        if reference is None:
            self._reference = counter
            return CheckResult.OK, 0
        delta = (counter - reference) % COUNTER_MODULUS
        if delta == 0:
            return CheckResult.REPEATED, 0
        self._reference = counter
        if self.state is E2EState.NO_DATA:  # after a time-out: re-seeded by a new counter
            return CheckResult.OK, 0
        if delta > self._cfg.max_delta:
            return CheckResult.WRONG_SEQUENCE, 0
        if delta == 1:
            return CheckResult.OK, 0
        return CheckResult.OK_SOME_LOST, delta - 1

    def check(self, counter: int, now: float) -> tuple[CounterStatus, int]:
        """Sequence check and supervision of a frame that passed every content check.

        Returns:
            The status and the number of frames this one reveals as lost.
        """
        result, lost = self.sequence(counter, now)
        trusted = self.supervise(result, now, lost)
        return counter_status(result, trusted), lost

    # ------------------------------------------------------------------ both profiles

    def expire(self, now: float) -> bool:
        """Fall back to ``NO_DATA`` if the last ok frame is older than the time-out.

        Returns:
            True if a time-out happened now.
        """
        if (
            self.state is not E2EState.NO_DATA
            and self.timeout is not None
            and self.last_ok is not None
            and now - self.last_ok > self.timeout
        ):
            self.timeouts += 1
            self.state = E2EState.NO_DATA
            self._window.clear()
            self._in_window = dict.fromkeys(CheckResult, 0)
            self._ok = self._bad = 0
            self._cached = None
            return True
        return False

    def error(self, now: float) -> None:
        """Account for a frame of this message that failed a content check."""
        self.supervise(CheckResult.ERROR, now)

    def supervise(self, result: CheckResult, now: float, lost: int = 0) -> bool:
        """Add one result to the window and step the state machine.

        Returns:
            True if the frame is to be delivered (ok and the message valid).
        """
        self.expire(now)
        self._cached = None
        self.results[result] += 1
        ok = result in OK_RESULTS
        if ok:
            self.last_ok = now
            self.lost += lost
        if self.state is E2EState.NO_DATA:
            if not ok:
                return False
            self.state = E2EState.SYNCING
        self._push(result, ok)
        self.state = self._next_state()
        return ok and self.state is E2EState.VALID

    def _push(self, result: CheckResult, ok: bool) -> None:
        window = self._window
        if len(window) == self._cfg.window_size:
            dropped = window.popleft()
            self._in_window[dropped] -= 1
            if dropped in OK_RESULTS:
                self._ok -= 1
            else:
                self._bad -= 1
        window.append(result)
        self._in_window[result] += 1
        if ok:
            self._ok += 1
        else:
            self._bad += 1

    def _next_state(self) -> E2EState:
        cfg, ok, bad, state = self._cfg, self._ok, self._bad, self.state
        if state is E2EState.SYNCING:
            if ok >= cfg.resync_frames and bad <= cfg.max_bad_init:
                return E2EState.VALID
            return E2EState.INVALID if bad > cfg.max_bad_init else state
        if state is E2EState.VALID:
            valid = ok >= cfg.min_ok_valid and bad <= cfg.max_bad_valid
            return state if valid else E2EState.INVALID
        if ok >= cfg.min_ok_invalid and bad <= cfg.max_bad_invalid:
            return E2EState.VALID
        return state

    def window_counts(self) -> WindowCounts:
        """The results in the current window, by kind."""
        seen = self._in_window
        return WindowCounts(
            ok=seen[CheckResult.OK] + seen[CheckResult.OK_SOME_LOST],
            repeated=seen[CheckResult.REPEATED],
            wrong_sequence=seen[CheckResult.WRONG_SEQUENCE],
            error=seen[CheckResult.ERROR],
        )

    def status(self, now: float) -> SupervisionStatus:
        """The supervision as of read time ``now`` (nothing changes).

        The daemon reads every message's status each tick; one that has not changed since
        the last read (no frame, no time-out, the same ``timed_out``) is that same object.
        """
        timeout = self.timeout
        last = self.last_ok
        timed_out = last is None or (timeout is not None and now - last > timeout)
        cached = self._cached
        if cached is not None and cached.timed_out == timed_out:
            return cached
        self._cached = status = SupervisionStatus(
            message=self.name,
            state=self.state,
            window=self.window_counts(),
            window_size=self._cfg.window_size,
            results=MappingProxyType(dict(self.results)),
            lost=self.lost,
            timeouts=self.timeouts,
            last_ok=last,
            timeout=timeout,
            timed_out=timed_out,
        )
        return status


def counter_status(result: CheckResult, trusted: bool) -> CounterStatus:
    """The frame status of a supervised ``result``."""
    if trusted:
        return CounterStatus.TRUSTED
    if result is CheckResult.REPEATED:
        return CounterStatus.REPEATED
    if result is CheckResult.WRONG_SEQUENCE:
        return CounterStatus.WRONG_SEQUENCE
    return CounterStatus.UNTRUSTED


class AliveCounter:
    """The sender's Profile 1 counter: 0, 1, ..., 14, 0, ..."""

    __slots__ = ("value",)

    def __init__(self, start: int = 0) -> None:
        """Start at ``start`` (0..14)."""
        if not 0 <= start < COUNTER_MODULUS:
            raise DriverConfigError(
                f"alive counter start must be in 0..{COUNTER_MODULUS - 1}, got {start}"
            )
        self.value = start

    def advance(self) -> None:
        """Step to the next value (call after a frame actually went out)."""
        self.value = (self.value + 1) % COUNTER_MODULUS
