"""End-to-end protection: CRC-8 over data ID and payload, alive counter, receiver state machine.

Modelled on AUTOSAR E2E Profile 1 / 11 (what automotive ECUs use on classic CAN):

**CRC.** CRC-8 SAE J1850 — polynomial 0x1D, initial value 0xFF, final XOR 0xFF, no
reflection; its published check value for the ASCII bytes ``123456789`` is 0x4B. It is
computed over the *data ID* (the 11-bit frame identifier, low byte then high byte, as
Profile 1's "both bytes" data-ID mode) followed by every payload byte except the CRC
byte itself. Mixing the identifier in catches a frame that is intact but arrives under
the wrong identifier (a masquerading or mis-routed frame). The lookup table is generated
from the ``crc`` library's definition of that polynomial, and tests check every result
against the library.

**Alive counter.** Four bits, +1 per frame sent, wrapping 15 -> 0.

**Receiver state machine** (one :class:`E2EMonitor` per message). Only frames that
passed every other check (length, CRC, ranges, redundant copies) reach it. Let
``delta = (counter - last_counter) mod 16``:

=========================  =========================================================
condition                  outcome
=========================  =========================================================
first frame (``NO_DATA``)  reference taken, streak = 1; trusted only if N <= 1
gap > timeout              counted as a timeout, then treated as a first frame
``delta == 0``             ``REPEATED``: rejected; state, reference and time unchanged
``delta == 1``             streak += 1
``2 <= delta <= max``      ``delta - 1`` frames counted lost; streak = 1
``delta > max_delta``      ``WRONG_SEQUENCE``: rejected; reference resynchronised, streak = 0
=========================  =========================================================

After each accepted counter the state is ``VALID`` when streak >= N
(``resync_frames``) and ``SYNCING`` otherwise; data is trusted only in ``VALID``. So
after start-up, a loss, a jump or a timeout, the receiver needs N consecutive good
frames before it trusts the message again. The timeout (``timeout_cycles`` periods, at
least ``min_timeout_s``) also catches losses the 4-bit counter cannot see: 16 lost
frames bring the counter back to the value it would have had.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import crc

from ._config import from_mapping
from .errors import DriverConfigError

#: The CRC definition (the ``crc`` library's catalogue entry).
CRC8_SAE_J1850 = crc.Crc8.SAEJ1850.value
#: Published check value of CRC-8 SAE J1850 for b"123456789".
CRC8_SAE_J1850_CHECK = 0x4B
#: Counter modulus (4-bit alive counter).
COUNTER_MODULUS = 16
# A gap of 16 lost frames is invisible to the counter; the time-out must fire before the
# 17th period. Keep a margin for frames the receiver itself stamps late.
_MAX_TIMEOUT_CYCLES = 12.0


def _make_table() -> tuple[int, ...]:
    # The byte-wise table of the polynomial alone (init 0, no final XOR), taken from the
    # crc library so the polynomial is defined in exactly one well-tested place.
    cfg = CRC8_SAE_J1850
    bare = crc.Calculator(
        crc.Configuration(
            width=cfg.width,
            polynomial=cfg.polynomial,
            init_value=0,
            final_xor_value=0,
            reverse_input=False,
            reverse_output=False,
        )
    )
    return tuple(bare.checksum(bytes([i])) for i in range(256))


_TABLE = _make_table()
_INIT = CRC8_SAE_J1850.init_value
_XOR_OUT = CRC8_SAE_J1850.final_xor_value


def crc8(data: bytes | bytearray) -> int:
    """CRC-8 SAE J1850 of ``data`` (table-driven; equals ``crc.Calculator(SAEJ1850)``)."""
    reg = _INIT
    table = _TABLE
    for byte in data:
        reg = table[reg ^ byte]
    return reg ^ _XOR_OUT


def e2e_crc(data_id: int, payload: bytes | bytearray, crc_byte: int) -> int:
    """The E2E CRC of a frame: CRC-8 over the data ID (low, high byte) and the payload.

    Args:
        data_id: The frame identifier (11 bits).
        payload: The whole frame payload; the byte at ``crc_byte`` is skipped.
        crc_byte: Index of the CRC byte in ``payload``.
    """
    reg = _INIT
    table = _TABLE
    reg = table[reg ^ (data_id & 0xFF)]
    reg = table[reg ^ ((data_id >> 8) & 0xFF)]
    for i, byte in enumerate(payload):
        if i != crc_byte:
            reg = table[reg ^ byte]
    return reg ^ _XOR_OUT


@dataclass(frozen=True)
class E2EConfig:
    """Parameters of the receiver's E2E state machine (one set for every message)."""

    max_delta: int = 3
    """Largest counter step accepted (``max_delta - 1`` lost frames); larger is a jump."""
    resync_frames: int = 2
    """Consecutive good frames needed before a message is trusted (after start, loss, jump)."""
    timeout_cycles: float | None = 5.0
    """A gap longer than this many nominal periods is a loss of unknown size (None: off,
    for simulations that may run slower than real time)."""
    min_timeout_s: float = 0.1
    """Floor of the gap time-out, so scheduling jitter of fast messages is not a loss."""

    def __post_init__(self) -> None:
        if not 1 <= self.max_delta < COUNTER_MODULUS - 1:
            raise DriverConfigError(
                f"e2e.max_delta must be in 1..{COUNTER_MODULUS - 2}, got {self.max_delta}"
            )
        if self.resync_frames < 1:
            raise DriverConfigError(f"e2e.resync_frames must be >= 1, got {self.resync_frames}")
        if self.timeout_cycles is not None and not (
            math.isfinite(self.timeout_cycles) and self.timeout_cycles > 1
        ):
            raise DriverConfigError(
                f"e2e.timeout_cycles must be > 1 (or null), got {self.timeout_cycles}"
            )
        if not (math.isfinite(self.min_timeout_s) and self.min_timeout_s >= 0):
            raise DriverConfigError(f"e2e.min_timeout_s must be >= 0, got {self.min_timeout_s}")

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "<e2e>") -> E2EConfig:
        """Build from a config mapping; unknown keys and wrong types are refused."""
        return from_mapping(cls, data, source)

    def timeout_for(self, name: str, cycle_time: float) -> float | None:
        """Gap time-out of a message with nominal period ``cycle_time`` (s), or None.

        Raises:
            DriverConfigError: the time-out would let a counter wrap go unnoticed.
        """
        if self.timeout_cycles is None:
            return None
        timeout = max(self.timeout_cycles * cycle_time, self.min_timeout_s)
        if timeout > _MAX_TIMEOUT_CYCLES * cycle_time:
            raise DriverConfigError(
                f"e2e: the gap time-out of {name} ({timeout * 1e3:.0f} ms) exceeds "
                f"{_MAX_TIMEOUT_CYCLES:g} periods of {cycle_time * 1e3:.0f} ms: 16 lost frames "
                "would wrap the 4-bit counter unnoticed; lower timeout_cycles or min_timeout_s"
            )
        return timeout


class E2EState(StrEnum):
    """State of one message's E2E monitor."""

    NO_DATA = "no_data"
    """Nothing received yet (or since a time-out)."""
    SYNCING = "syncing"
    """Receiving, but not yet N consecutive good frames: data not trusted."""
    VALID = "valid"
    """Trusted: data is delivered."""


class CounterStatus(StrEnum):
    """What the state machine made of one frame's counter."""

    TRUSTED = "trusted"
    """Deliver the frame."""
    UNTRUSTED = "untrusted"
    """Counter accepted, but the message is still syncing: withhold the frame."""
    REPEATED = "repeated"
    """Same counter as the last accepted frame: reject."""
    WRONG_SEQUENCE = "wrong_sequence"
    """Counter jumped by more than ``max_delta``: reject and resynchronise."""


class E2EMonitor:
    """The receiver state machine of one E2E-protected message (see the module doc)."""

    __slots__ = (
        "_max_delta",
        "_need",
        "last_counter",
        "last_time",
        "lost",
        "name",
        "repeated",
        "state",
        "streak",
        "timeout",
        "timeouts",
        "wrong_sequence",
    )

    def __init__(self, name: str, config: E2EConfig, cycle_time: float) -> None:
        """Create the monitor of message ``name`` with nominal period ``cycle_time`` (s)."""
        self.name = name
        self._max_delta = config.max_delta
        self._need = config.resync_frames
        self.timeout = config.timeout_for(name, cycle_time)
        self.state = E2EState.NO_DATA
        self.last_counter = 0
        self.last_time = 0.0
        self.streak = 0
        self.lost = 0
        self.repeated = 0
        self.wrong_sequence = 0
        self.timeouts = 0

    def check(self, counter: int, now: float) -> tuple[CounterStatus, int]:
        """Feed the counter of a frame that passed every other check, received at ``now``.

        Returns:
            The status and the number of frames this one reveals as lost.
        """
        if (
            self.state is not E2EState.NO_DATA
            and self.timeout is not None
            and now - self.last_time > self.timeout
        ):
            self.timeouts += 1
            self.state = E2EState.NO_DATA
        if self.state is E2EState.NO_DATA:
            self.last_counter, self.last_time, self.streak = counter, now, 1
            return self._settle(), 0
        delta = (counter - self.last_counter) % COUNTER_MODULUS
        if delta == 0:
            self.repeated += 1
            return CounterStatus.REPEATED, 0
        self.last_counter, self.last_time = counter, now
        if delta > self._max_delta:
            self.wrong_sequence += 1
            self.streak = 0
            self.state = E2EState.SYNCING
            return CounterStatus.WRONG_SEQUENCE, 0
        lost = delta - 1
        if lost:
            self.lost += lost
            self.streak = 1
        else:
            self.streak += 1
        return self._settle(), lost

    def _settle(self) -> CounterStatus:
        if self.streak >= self._need:
            self.state = E2EState.VALID
            return CounterStatus.TRUSTED
        self.state = E2EState.SYNCING
        return CounterStatus.UNTRUSTED


class AliveCounter:
    """The sender's 4-bit alive counter: 0, 1, ..., 15, 0, ..."""

    __slots__ = ("value",)

    def __init__(self, start: int = 0) -> None:
        """Start at ``start`` (0..15)."""
        if not 0 <= start < COUNTER_MODULUS:
            raise DriverConfigError(f"alive counter start must be in 0..15, got {start}")
        self.value = start

    def advance(self) -> None:
        """Step to the next value (call after a frame actually went out)."""
        self.value = (self.value + 1) % COUNTER_MODULUS
