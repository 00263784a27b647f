"""CRC-8 SAE J1850 against its check value and the crc library; every state-machine transition."""

from __future__ import annotations

import crc
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from paretochair.drivers.e2e import (
    CRC8_SAE_J1850_CHECK,
    AliveCounter,
    CounterStatus,
    E2EConfig,
    E2EMonitor,
    E2EState,
    crc8,
    e2e_crc,
)
from paretochair.drivers.errors import DriverConfigError

LIBRARY = crc.Calculator(crc.Crc8.SAEJ1850.value)
PERIOD = 0.02  # a 20 ms message


def test_check_value_of_the_published_polynomial():
    assert CRC8_SAE_J1850_CHECK == 0x4B
    assert crc8(b"123456789") == 0x4B
    assert LIBRARY.checksum(b"123456789") == 0x4B


@settings(max_examples=300)
@given(st.binary(max_size=16))
def test_table_crc_equals_the_crc_library(data):
    assert crc8(data) == LIBRARY.checksum(data)


@settings(max_examples=300)
@given(st.integers(0, 0x7FF), st.binary(min_size=1, max_size=8), st.data())
def test_e2e_crc_covers_data_id_and_payload_but_not_the_crc_byte(data_id, payload, data):
    crc_byte = data.draw(st.integers(0, len(payload) - 1))
    covered = bytes([data_id & 0xFF, data_id >> 8]) + payload[:crc_byte] + payload[crc_byte + 1 :]
    assert e2e_crc(data_id, payload, crc_byte) == LIBRARY.checksum(covered)
    # The CRC byte's own value does not matter; every other byte and the id do.
    changed = bytearray(payload)
    changed[crc_byte] ^= 0xFF
    assert e2e_crc(data_id, changed, crc_byte) == e2e_crc(data_id, payload, crc_byte)


@given(st.integers(0, 0x7FF), st.binary(min_size=2, max_size=8), st.integers(1, 63))
def test_any_single_bit_error_is_detected(data_id, payload, bit):
    bit %= 8 * len(payload) - 8
    flipped = bytearray(payload)
    index = 1 + bit // 8  # never the CRC byte (0)
    flipped[index] ^= 1 << (bit % 8)
    assert e2e_crc(data_id, flipped, 0) != e2e_crc(data_id, payload, 0)


def test_same_payload_under_another_identifier_has_another_crc():
    payload = bytes([0, 1, 2, 3, 4, 5])
    assert e2e_crc(0x020, payload, 0) != e2e_crc(0x050, payload, 0)


def monitor(**kw) -> E2EMonitor:
    return E2EMonitor("M", E2EConfig(**kw), PERIOD)


def feed(m: E2EMonitor, counters, start=0.0):
    t = start
    out = []
    for c in counters:
        t += PERIOD
        out.append(m.check(c, t))
    return out, t


def test_startup_needs_n_consecutive_good_frames():
    m = monitor(resync_frames=3)
    assert m.state is E2EState.NO_DATA
    results, _ = feed(m, [5, 6, 7, 8])
    assert [s for s, _ in results] == [
        CounterStatus.UNTRUSTED,
        CounterStatus.UNTRUSTED,
        CounterStatus.TRUSTED,
        CounterStatus.TRUSTED,
    ]
    assert m.state is E2EState.VALID


def test_single_good_frame_trusts_at_once_when_n_is_one():
    m = monitor(resync_frames=1)
    assert m.check(9, 0.0) == (CounterStatus.TRUSTED, 0)
    assert m.state is E2EState.VALID


def test_counter_wraps_from_15_to_0():
    m = monitor()
    results, _ = feed(m, [14, 15, 0, 1])
    assert [s for s, _ in results][1:] == [CounterStatus.TRUSTED] * 3
    assert m.lost == 0


def test_small_gap_is_accepted_counted_lost_and_needs_resync():
    m = monitor(max_delta=3, resync_frames=2)
    _, t = feed(m, [0, 1, 2])
    assert m.state is E2EState.VALID
    status, lost = m.check(5, t + 3 * PERIOD)  # 3 and 4 lost: delta 3 = max_delta
    assert (status, lost) == (CounterStatus.UNTRUSTED, 2)
    assert m.state is E2EState.SYNCING
    assert m.lost == 2
    assert m.check(6, t + 4 * PERIOD) == (CounterStatus.TRUSTED, 0)
    assert m.state is E2EState.VALID


def test_small_gap_with_n_one_stays_valid():
    m = monitor(resync_frames=1)
    _, t = feed(m, [0, 1])
    assert m.check(3, t + 2 * PERIOD) == (CounterStatus.TRUSTED, 1)
    assert m.state is E2EState.VALID


def test_repeated_counter_is_rejected_without_changing_state():
    m = monitor()
    _, t = feed(m, [0, 1, 2])
    assert m.check(2, t + PERIOD) == (CounterStatus.REPEATED, 0)
    assert m.state is E2EState.VALID
    assert m.repeated == 1
    assert m.check(3, t + 2 * PERIOD) == (CounterStatus.TRUSTED, 0)
    # A repeat does not refresh the time-out: a stuck sender cannot keep a message alive.
    assert m.last_time == pytest.approx(t + 2 * PERIOD)


def test_repeat_while_syncing_is_rejected_too():
    m = monitor(resync_frames=3)
    m.check(0, 0.0)
    assert m.check(0, 0.02)[0] is CounterStatus.REPEATED
    assert m.state is E2EState.SYNCING


def test_large_jump_is_rejected_and_resynchronises():
    m = monitor(max_delta=3, resync_frames=2)
    _, t = feed(m, [0, 1, 2])
    assert m.check(9, t + PERIOD) == (CounterStatus.WRONG_SEQUENCE, 0)
    assert m.state is E2EState.SYNCING
    assert m.wrong_sequence == 1
    assert m.lost == 0
    assert m.check(10, t + 2 * PERIOD)[0] is CounterStatus.UNTRUSTED  # streak 1 of 2
    assert m.check(11, t + 3 * PERIOD)[0] is CounterStatus.TRUSTED


def test_gap_longer_than_the_timeout_restarts_synchronisation():
    m = monitor(timeout_cycles=5.0, min_timeout_s=0.0, resync_frames=2)
    _, t = feed(m, [0, 1, 2])
    # The next counter is in sequence, but it comes 0.2 s (10 periods) later.
    assert m.check(3, t + 0.2) == (CounterStatus.UNTRUSTED, 0)
    assert m.timeouts == 1
    assert m.state is E2EState.SYNCING
    assert m.check(4, t + 0.22)[0] is CounterStatus.TRUSTED


def test_sixteen_lost_frames_are_caught_by_the_timeout_not_the_counter():
    m = monitor()
    _, t = feed(m, [0, 1, 2])
    # 16 frames lost: the counter reads 3 again, exactly as if nothing was lost.
    status, lost = m.check(3, t + 17 * PERIOD)
    assert status is CounterStatus.UNTRUSTED
    assert lost == 0
    assert m.timeouts == 1


def test_timeout_can_be_disabled_for_slow_simulations():
    m = monitor(timeout_cycles=None)
    _, t = feed(m, [0, 1])
    assert m.check(2, t + 100.0) == (CounterStatus.TRUSTED, 0)
    assert m.timeout is None


def test_timeout_uses_the_floor_for_fast_messages():
    m = E2EMonitor("J", E2EConfig(timeout_cycles=5.0, min_timeout_s=0.1), 0.01)
    assert m.timeout == pytest.approx(0.1)


def test_timeout_that_lets_the_counter_wrap_unnoticed_is_refused():
    with pytest.raises(DriverConfigError, match="16 lost frames"):
        E2EMonitor("Fast", E2EConfig(min_timeout_s=0.5), 0.01)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"max_delta": 0}, "max_delta"),
        ({"max_delta": 15}, "max_delta"),
        ({"resync_frames": 0}, "resync_frames"),
        ({"timeout_cycles": 0.5}, "timeout_cycles"),
        ({"timeout_cycles": float("nan")}, "timeout_cycles"),
        ({"min_timeout_s": -1.0}, "min_timeout_s"),
    ],
)
def test_bad_e2e_config_is_refused(kw, match):
    with pytest.raises(DriverConfigError, match=match):
        E2EConfig(**kw)


def test_e2e_config_from_mapping_refuses_unknown_keys_and_wrong_types():
    assert E2EConfig.from_mapping({"max_delta": 2, "timeout_cycles": None}).max_delta == 2
    with pytest.raises(DriverConfigError, match=r"cfg.yaml: unknown key.*'max_detla'"):
        E2EConfig.from_mapping({"max_detla": 2}, "cfg.yaml")
    with pytest.raises(DriverConfigError, match="resync_frames: expected an integer"):
        E2EConfig.from_mapping({"resync_frames": "2"})
    with pytest.raises(DriverConfigError, match=r"cfg.yaml: .*max_delta"):
        E2EConfig.from_mapping({"max_delta": 99}, "cfg.yaml")


def test_alive_counter_wraps():
    c = AliveCounter(14)
    seen = []
    for _ in range(4):
        seen.append(c.value)
        c.advance()
    assert seen == [14, 15, 0, 1]
    with pytest.raises(DriverConfigError):
        AliveCounter(16)
