"""AUTOSAR E2E Profile 1 against its published examples; every supervision transition."""

from __future__ import annotations

import crc
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from paretochair.drivers.e2e import (
    CRC8_P01,
    CRC8_SAE_J1850,
    CRC8_SAE_J1850_CHECK,
    AliveCounter,
    CheckResult,
    CounterStatus,
    E2EConfig,
    E2EMonitor,
    E2EState,
    crc8,
    e2e_crc,
)
from paretochair.drivers.errors import DriverConfigError

P01 = crc.Calculator(CRC8_P01)
PERIOD = 0.02  # a 20 ms message

# AUTOSAR PRS_E2EProtocol, "E2E Profile 1 Protocol Examples" (Data ID 0x123, data
# ID mode BOTH, CRC offset 0, counter offset 8, 8 bytes of zeros): the frame bytes 0 and 1
# for counter 0 and counter 1. Independent implementations test against the same values.
PRS_P01_BOTH = [(0, 0xCC), (1, 0x91)]


def test_the_polynomial_is_the_libraries_sae_j1850():
    catalogue = crc.Calculator(CRC8_SAE_J1850)
    assert catalogue.checksum(b"123456789") == CRC8_SAE_J1850_CHECK == 0x4B
    assert CRC8_P01.polynomial == 0x1D
    assert (CRC8_P01.init_value, CRC8_P01.final_xor_value) == (0x00, 0x00)


@pytest.mark.parametrize(("counter", "expected"), PRS_P01_BOTH)
def test_published_profile1_examples(counter, expected):
    frame = bytearray(8)
    frame[1] = counter  # counter in the low nibble of byte 1
    assert e2e_crc(0x123, frame, 0) == expected


def test_the_issue_frame_gives_the_profile1_crc():
    # EStopState "pressed", counter 0 (issue 13): 0x7C under the old scheme, 0x25 in P01
    assert e2e_crc(0x010, bytes([0x00, 0x00, 0x00]), 0) == 0x25


@settings(max_examples=300)
@given(st.binary(max_size=16))
def test_table_crc_equals_the_crc_library(data):
    assert crc8(data) == P01.checksum(data)


@settings(max_examples=300)
@given(st.integers(0, 0x7FF), st.binary(min_size=1, max_size=8), st.data())
def test_e2e_crc_covers_data_id_and_payload_but_not_the_crc_byte(data_id, payload, data):
    crc_byte = data.draw(st.integers(0, len(payload) - 1))
    covered = bytes([data_id & 0xFF, data_id >> 8]) + payload[:crc_byte] + payload[crc_byte + 1 :]
    assert e2e_crc(data_id, payload, crc_byte) == P01.checksum(covered)
    changed = bytearray(payload)
    changed[crc_byte] ^= 0xFF
    assert e2e_crc(data_id, changed, crc_byte) == e2e_crc(data_id, payload, crc_byte)


@given(st.integers(0, 0x7FF), st.binary(min_size=2, max_size=8), st.integers(1, 63))
def test_any_single_bit_error_is_detected(data_id, payload, bit):
    bit %= 8 * len(payload) - 8
    flipped = bytearray(payload)
    flipped[1 + bit // 8] ^= 1 << (bit % 8)  # never the CRC byte (0)
    assert e2e_crc(data_id, flipped, 0) != e2e_crc(data_id, payload, 0)


def test_same_payload_under_another_identifier_has_another_crc():
    payload = bytes([0, 1, 2, 3, 4, 5])
    assert e2e_crc(0x020, payload, 0) != e2e_crc(0x050, payload, 0)


# ----------------------------------------------------------------------------- monitor


def monitor(**kw) -> E2EMonitor:
    return E2EMonitor("M", E2EConfig(**kw), PERIOD)


def feed(m: E2EMonitor, counters, start=0.0):
    t = start
    out = []
    for c in counters:
        t += PERIOD
        out.append(m.check(c, t))
    return [s for s, _ in out], t


T, U, R, W = (
    CounterStatus.TRUSTED,
    CounterStatus.UNTRUSTED,
    CounterStatus.REPEATED,
    CounterStatus.WRONG_SEQUENCE,
)


def test_startup_needs_resync_frames_ok_results():
    m = monitor(resync_frames=3)
    assert m.state is E2EState.NO_DATA
    statuses, _ = feed(m, [5, 6, 7, 8])
    assert statuses == [U, U, T, T]
    assert m.state is E2EState.VALID


def test_single_good_frame_trusts_at_once_when_resync_is_one():
    m = monitor(resync_frames=1)
    assert m.check(9, 0.0) == (T, 0)
    assert m.state is E2EState.VALID


def test_counter_wraps_from_14_to_0():
    m = monitor()
    statuses, _ = feed(m, [13, 14, 0, 1])
    assert statuses[1:] == [T] * 3
    assert m.lost == 0


def test_one_lost_frame_keeps_the_message_trusted():
    """Profile 1's OKSOMELOST: up to max_delta - 1 lost frames cost no trust."""
    m = monitor(max_delta=3)
    _, t = feed(m, [0, 1, 2])
    assert m.check(4, t + 2 * PERIOD) == (T, 1)
    assert m.check(7, t + 5 * PERIOD) == (T, 2)  # delta 3 = max_delta: two lost, kept
    assert m.state is E2EState.VALID
    assert m.lost == 3
    assert m.results[CheckResult.OK_SOME_LOST] == 2


def test_repeated_counter_is_rejected_and_never_refreshes_the_time():
    m = monitor()
    _, t = feed(m, [0, 1, 2])
    assert m.check(2, t + PERIOD) == (R, 0)
    assert m.state is E2EState.VALID  # one bad result is within max_bad_valid
    assert m.check(3, t + 2 * PERIOD) == (T, 0)
    assert m.last_ok == pytest.approx(t + 2 * PERIOD)


def test_repeats_make_the_message_invalid_and_recovery_needs_a_clean_window():
    m = monitor(window_size=8, max_bad_valid=1, min_ok_invalid=4, max_bad_invalid=0)
    _, t = feed(m, [0, 1, 2])
    statuses, t = feed(m, [2, 2], t)
    assert statuses == [R, R]
    assert m.state is E2EState.INVALID
    statuses, t = feed(m, [3, 4, 5, 6, 7, 8, 9, 10], t)
    # the window holds 3 ok + 2 repeats; the repeats leave the 8 slots at the 8th result
    assert statuses == [U] * 7 + [T]
    assert m.state is E2EState.VALID


def test_frozen_counter_never_reseeds_the_reference_not_even_after_a_timeout():
    m = monitor()
    _, t = feed(m, [0, 1, 2])
    for k in range(50):  # the sender is stuck for a second
        status, _ = m.check(2, t + (k + 1) * PERIOD)
        assert status is R
    assert m.timeouts == 1
    assert m.state is E2EState.NO_DATA
    t += 51 * PERIOD
    # its first fresh frame re-seeds and restarts supervision: not trusted at once
    assert m.check(3, t)[0] is U
    assert m.check(4, t + PERIOD)[0] is T


def test_large_jump_is_rejected_and_reseeds():
    m = monitor(max_delta=3)
    _, t = feed(m, [0, 1, 2])
    assert m.check(9, t + PERIOD) == (W, 0)
    assert m.results[CheckResult.WRONG_SEQUENCE] == 1
    assert m.check(10, t + 2 * PERIOD)[0] is T  # in sequence with the new reference
    assert m.lost == 0


def test_errors_cost_trust_like_repeats():
    m = monitor()
    _, t = feed(m, [0, 1, 2])
    m.error(t + PERIOD)
    assert m.state is E2EState.VALID
    m.error(t + 2 * PERIOD)
    assert m.state is E2EState.INVALID
    assert m.window_counts().error == 2
    assert m.check(5, t + 3 * PERIOD)[0] is U


def test_errors_before_any_ok_frame_leave_no_data():
    m = monitor()
    m.error(0.0)
    assert m.state is E2EState.NO_DATA
    assert m.results[CheckResult.ERROR] == 1


def test_errors_while_syncing_make_the_message_invalid():
    m = monitor(resync_frames=3, max_bad_init=1)
    m.check(0, 0.0)
    m.error(0.02)
    assert m.state is E2EState.SYNCING
    m.error(0.04)
    assert m.state is E2EState.INVALID


def test_gap_longer_than_the_timeout_restarts_synchronisation():
    m = monitor(timeout_cycles=5.0, min_timeout_s=0.0, resync_frames=2)
    _, t = feed(m, [0, 1, 2])
    assert m.check(3, t + 0.2) == (U, 0)
    assert m.timeouts == 1
    assert m.state is E2EState.SYNCING
    assert m.check(4, t + 0.22)[0] is T


def test_fifteen_and_sixteen_lost_frames_are_caught_by_the_timeout():
    m = monitor()
    _, t = feed(m, [0, 1, 2])
    # 15 lost: the counter repeats; 16 lost: it looks like none lost. Both are time-outs.
    assert m.check(2, t + 16 * PERIOD)[0] is R
    assert m.check(3, t + 17 * PERIOD)[0] is U
    assert m.timeouts == 1


def test_status_reports_timed_out_at_read_time():
    m = monitor()
    _, t = feed(m, [0, 1])
    assert m.status(t).trusted
    late = m.status(t + 1.0)
    assert late.timed_out
    assert not late.trusted
    assert late.state is E2EState.VALID  # nothing arrived to change it
    assert late.window.ok == 2
    assert monitor().status(0.0).timed_out  # nothing received: never trusted


def test_timeout_can_be_disabled_for_slow_simulations():
    m = monitor(timeout_cycles=None)
    _, t = feed(m, [0, 1])
    assert m.check(2, t + 100.0) == (T, 0)
    assert m.timeout is None


def test_timeout_uses_the_floor_for_fast_messages():
    m = E2EMonitor("J", E2EConfig(timeout_cycles=5.0, min_timeout_s=0.1), 0.01)
    assert m.timeout == pytest.approx(0.1)


def test_timeout_that_lets_the_counter_wrap_unnoticed_is_refused():
    with pytest.raises(DriverConfigError, match="15 lost frames"):
        E2EMonitor("Fast", E2EConfig(min_timeout_s=0.5), 0.01)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"max_delta": 0}, "max_delta"),
        ({"max_delta": 14}, "max_delta"),
        ({"resync_frames": 0}, "resync_frames"),
        ({"timeout_cycles": 0.5}, "timeout_cycles"),
        ({"timeout_cycles": float("nan")}, "timeout_cycles"),
        ({"min_timeout_s": -1.0}, "min_timeout_s"),
        ({"window_size": 4, "resync_frames": 5}, "resync_frames must be <= window_size"),
        ({"window_size": 4, "max_bad_valid": 4}, "max_bad_valid must be < window_size"),
        ({"max_bad_invalid": 2, "max_bad_valid": 1}, "leaving INVALID"),
        ({"max_delta": True}, "max_delta"),
        ({"max_delta": "3"}, "max_delta"),
    ],
)
def test_bad_e2e_config_is_refused(kw, match):
    with pytest.raises(DriverConfigError, match=match):
        E2EConfig(**kw)


def test_e2e_config_from_mapping_names_file_and_key():
    assert E2EConfig.from_mapping({"max_delta": 2, "timeout_cycles": None}).max_delta == 2
    with pytest.raises(DriverConfigError, match=r"^cfg.yaml: max_detla: unknown key"):
        E2EConfig.from_mapping({"max_detla": 2}, "cfg.yaml")
    with pytest.raises(DriverConfigError, match=r"cfg.yaml: resync_frames: .*valid integer"):
        E2EConfig.from_mapping({"resync_frames": "2"}, "cfg.yaml")
    with pytest.raises(DriverConfigError, match=r"^cfg.yaml: max_delta: .*less than or equal"):
        E2EConfig.from_mapping({"max_delta": 99}, "cfg.yaml")
    with pytest.raises(DriverConfigError, match=r"cfg.yaml: min_timeout_s: .*valid number"):
        E2EConfig.from_mapping({"min_timeout_s": True}, "cfg.yaml")


def test_alive_counter_wraps_at_14():
    c = AliveCounter(13)
    seen = []
    for _ in range(4):
        seen.append(c.value)
        c.advance()
    assert seen == [13, 14, 0, 1]
    with pytest.raises(DriverConfigError):
        AliveCounter(15)


_EVENT = st.tuples(
    st.sampled_from(["next", "same", "jump", "error"]),
    st.sampled_from([PERIOD, PERIOD, PERIOD, 3 * PERIOD, 0.5]),  # 0.5 s: a time-out
    st.booleans(),  # read the status after this event
)


def _replay(events, cfg):
    """A fresh monitor fed ``events``; the last event's time."""
    m = E2EMonitor("M", cfg, PERIOD)
    t, counter = 0.0, 0
    for kind, gap, _ in events:
        t += gap
        if kind == "error":
            m.error(t)
            continue
        counter = {"next": counter + 1, "same": counter, "jump": counter + 7}[kind] % 15
        m.check(counter, t)
    return m, t


@settings(max_examples=150, deadline=None)
@given(st.lists(_EVENT, min_size=1, max_size=40))
def test_a_status_read_again_and_again_equals_one_read_once(events):
    # the monitor hands out the same status object while nothing changed (the daemon
    # reads every message's status each tick): reading it often must never show a
    # stale window, state, count or time-out against a monitor read only once
    cfg = E2EConfig(timeout_cycles=5.0, min_timeout_s=0.1)
    often = E2EMonitor("M", cfg, PERIOD)
    t, counter = 0.0, 0
    for i, (kind, gap, read) in enumerate(events):
        t += gap
        if kind == "error":
            often.error(t)
        else:
            counter = {"next": counter + 1, "same": counter, "jump": counter + 7}[kind] % 15
            often.check(counter, t)
        for now in (t, t + 0.3) if read else ():
            once, _ = _replay(events[: i + 1], cfg)
            assert often.status(now) == once.status(now)
