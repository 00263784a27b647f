"""Fuzzing: thousands of random, corrupted and valid frames on the chair's and random IDs.

An independent oracle (cantools' scaled decode and the ``crc`` library, not the driver's
code) says which frames are valid; the driver must never accept one it calls invalid,
never raise, and account for every frame.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Any

import can
import crc
import numpy as np
import pytest

from paretochair.drivers.bus import BusConfig, open_bus
from paretochair.drivers.decoder import Accepted, FrameDecoder, RejectReason
from paretochair.drivers.e2e import E2EConfig
from paretochair.drivers.receiver import Receiver, ReceiverConfig

from .helpers import CODEC, PROTOCOL, frame, unique_channel

CRC = crc.Calculator(crc.Crc8.SAEJ1850.value)
DB = PROTOCOL.database
SPECS = list(PROTOCOL.messages.values())
MAX_DELTA = 3


def oracle_valid(msg: can.Message) -> bool:
    """Is ``msg`` a valid frame of the protocol (content only, not sequencing)?"""
    if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd:
        return False
    try:
        m: Any = DB.get_message_by_frame_id(msg.arbitration_id)
    except KeyError:
        return False
    data = bytes(msg.data)
    if len(data) != m.length:
        return False
    attrs = m.dbc.attributes
    if "E2EProtected" in attrs and attrs["E2EProtected"].value == 1:
        covered = bytes([msg.arbitration_id & 0xFF, msg.arbitration_id >> 8]) + data[1:]
        if CRC.checksum(covered) != data[0]:
            return False
    try:
        scaled: dict[str, Any] = m.decode(data, decode_choices=False, scaling=True)
        raw: dict[str, Any] = m.decode(data, decode_choices=False, scaling=False)
    except Exception:
        return False
    for name, value in scaled.items():
        sig = m.get_signal_by_name(name)
        if sig.minimum is not None and value < sig.minimum - 1e-9:
            return False
        if sig.maximum is not None and value > sig.maximum + 1e-9:
            return False
        if sig.choices and raw[name] not in sig.choices:
            return False
        copy_of = sig.dbc.attributes.get("InvertedCopyOf") if sig.dbc else None
        if copy_of is not None and copy_of.value:
            mask = (1 << sig.length) - 1
            if raw[name] & mask != ~raw[copy_of.value] & mask:
                return False
    return True


def _random_raw(rng: np.random.Generator, spec, in_range: bool) -> dict[str, int]:
    raw: dict[str, int] = {}
    mux = None
    if spec.multiplexer is not None:
        mux = int(rng.choice(sorted(spec.mux_values)))
        raw[spec.multiplexer] = mux
    for sig in spec.payload_signals(mux):
        if in_range:
            lo, hi = sig.raw_min, sig.raw_max
        else:
            lo, hi = (
                (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1)
                if sig.is_signed
                else (
                    0,
                    (1 << sig.length) - 1,
                )
            )
        raw[sig.name] = int(rng.integers(lo, hi, endpoint=True))
    return raw


def _corrupt_copy(rng: np.random.Generator, spec, counter) -> bytes:
    data = bytearray(CODEC.pack(spec, _random_raw(rng, spec, True), counter))
    raw = PROTOCOL.decode_raw(spec, data)
    copy, _ = spec.redundant_pairs()[int(rng.integers(len(spec.redundant_pairs())))]
    bits = (raw[copy.name] & copy.mask) ^ (1 << int(rng.integers(copy.length)))
    if copy.is_signed and bits >= 1 << (copy.length - 1):
        bits -= 1 << copy.length
    raw[copy.name] = bits
    data = PROTOCOL.pack(spec, raw)
    if spec.e2e:
        covered = bytes([spec.frame_id & 0xFF, spec.frame_id >> 8]) + bytes(data[1:])
        data[0] = CRC.checksum(covered)
    return bytes(data)


def random_frames(seed: int, n: int) -> list[can.Message]:
    """A reproducible mix of valid, corrupted, random and odd frames."""
    rng = np.random.default_rng(seed)
    counters: defaultdict[str, int] = defaultdict(int)
    out = []
    for _ in range(n):
        kind = rng.random()
        spec = SPECS[int(rng.integers(len(SPECS)))]
        counter = None
        if spec.e2e:
            step = int(rng.choice([1, 1, 1, 1, 1, 1, 0, 2, 3, 4, 9]))
            counters[spec.name] = (counters[spec.name] + step) % 16
            counter = counters[spec.name]
        if kind < 0.45:  # valid, or valid with one bit flipped
            data = bytearray(CODEC.pack(spec, _random_raw(rng, spec, True), counter))
            if kind >= 0.25:
                bit = int(rng.integers(8 * len(data)))
                data[bit // 8] ^= 1 << (bit % 8)
            msg = frame(spec.frame_id, data)
        elif kind < 0.50 and spec.redundant_pairs():  # a corrupted redundant copy, CRC right
            msg = frame(spec.frame_id, _corrupt_copy(rng, spec, counter))
        elif kind < 0.60:  # raw values anywhere in the bit width, correct CRC and copies
            try:
                data = bytearray(CODEC.pack(spec, _random_raw(rng, spec, False), counter))
            except Exception:
                data = bytearray(rng.integers(0, 256, spec.length, dtype=np.uint8).tobytes())
            msg = frame(spec.frame_id, data)
        elif kind < 0.80:  # random bytes of a random length on a chair identifier
            length = int(rng.integers(0, 9))
            msg = frame(spec.frame_id, rng.integers(0, 256, length, dtype=np.uint8).tobytes())
        elif kind < 0.93:  # random identifier
            length = int(rng.integers(0, 9))
            ident = int(rng.integers(0, 0x800))
            msg = frame(ident, rng.integers(0, 256, length, dtype=np.uint8).tobytes())
        else:  # extended, remote, error frames
            odd = int(rng.integers(3))
            if odd == 0:
                msg = frame(spec.frame_id, bytes(spec.length), is_extended_id=True)
            elif odd == 1:
                msg = can.Message(
                    arbitration_id=spec.frame_id,
                    is_remote_frame=True,
                    dlc=spec.length,
                    is_extended_id=False,
                )
            else:
                msg = frame(
                    int(rng.integers(1, 0x400)),
                    rng.integers(0, 256, 8, dtype=np.uint8).tobytes(),
                    is_error_frame=True,
                )
        out.append(msg)
    return out


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_decoder_never_accepts_an_invalid_frame(seed):
    frames = random_frames(seed, 4000)
    decoder = FrameDecoder(CODEC, E2EConfig(max_delta=MAX_DELTA, resync_frames=2), simulation=True)
    last_valid_counter: dict[str, int] = {}
    accepted = 0
    for i, msg in enumerate(frames):
        outcome = decoder.feed(msg, i * 0.0005)
        valid = oracle_valid(msg)
        if isinstance(outcome, Accepted):
            accepted += 1
            assert valid, (msg, outcome)
            spec = PROTOCOL.by_id[msg.arbitration_id]
            if spec.e2e:
                prev = last_valid_counter.get(spec.name)
                assert prev is not None, "first frame of a message must not be trusted"
                assert outcome.counter is not None
                assert 1 <= (outcome.counter - prev) % 16 <= MAX_DELTA
        if valid and not msg.is_error_frame:
            spec = PROTOCOL.by_id[msg.arbitration_id]
            if spec.e2e:
                last_valid_counter[spec.name] = PROTOCOL.decode_raw(spec, msg.data)["counter"]
        if not valid and not msg.is_error_frame:
            assert not isinstance(outcome, Accepted)
    counts = decoder.counts()
    assert counts.frames == len(frames)
    assert (
        counts.total_accepted + counts.total_rejected + counts.total_ignored + counts.error_frames
        == len(frames)
    )
    assert counts.total_accepted == accepted > 100  # the mix exercises acceptance too
    reasons = counts.rejects_by_reason()
    assert RejectReason.INTERNAL_ERROR not in reasons
    assert set(reasons) == set(RejectReason) - {RejectReason.INTERNAL_ERROR}


def test_receiver_survives_a_fuzzed_bus():
    frames = random_frames(7, 3000)
    valid_values = defaultdict(list)
    for msg in frames:
        if oracle_valid(msg):
            spec = PROTOCOL.by_id[msg.arbitration_id]
            valid_values[spec.name].append(
                CODEC.bindings[spec.name].decode(PROTOCOL.decode_raw(spec, msg.data))
            )
    accepted: list[tuple[str, object]] = []
    channel = unique_channel()
    with (
        open_bus(BusConfig(interface="virtual", channel=channel)) as tx,
        open_bus(BusConfig(interface="virtual", channel=channel)) as rx,
        Receiver(
            rx,
            ReceiverConfig(simulation=True, e2e=E2EConfig(timeout_cycles=None)),
            on_accept=lambda name, s: accepted.append((name, s.value)),
        ) as receiver,
    ):
        for msg in frames:
            tx.bus.send(msg)
        snap = receiver.wait_for(lambda s: s.health.counts.frames == len(frames), 30.0)
    assert snap is not None
    health = snap.health
    assert health.reader_alive
    assert not health.reader_errors
    assert health.observer_errors == 0
    counts = health.counts
    assert (
        counts.total_accepted + counts.total_rejected + counts.total_ignored + counts.error_frames
        == len(frames)
    )
    assert RejectReason.INTERNAL_ERROR not in counts.rejects_by_reason()
    assert len(accepted) == counts.total_accepted > 50
    for name, value in accepted:
        assert value in valid_values[name], (name, value)
