"""Round trips of every message over its DBC ranges, checked against cantools; encode refusals."""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from paretochair.drivers.decoder import Accepted, FrameDecoder
from paretochair.drivers.e2e import E2EConfig, e2e_crc
from paretochair.drivers.errors import EncodeError
from paretochair.drivers.messages import (
    DaemonStatus,
    EStopState,
    Heartbeat,
    Joystick,
    Mode,
    NodeState,
    RangeGroup,
    RangeSegment,
    StopReason,
    VelocityCommand,
)
from paretochair.drivers.protocol import SignalKind
from paretochair.drivers.writer import FrameEncoder

from .helpers import CODEC, MESSAGE_NAMES, PROTOCOL, example_value, value_strategy

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _expected_cantools(spec, data):
    """cantools' own scaled decode, turned into the codec's field values."""
    return spec.db_message.decode(data, decode_choices=True, scaling=True)


@pytest.mark.parametrize("name", MESSAGE_NAMES)
def test_round_trip_of_every_message(name):
    spec = PROTOCOL.message(name)

    @SETTINGS
    @given(value=value_strategy(name), counter=st.integers(0, 15))
    def check(value, counter):
        got_spec, data = CODEC.encode(value, counter if spec.e2e else None)
        assert got_spec is spec
        assert len(data) == spec.length
        raw = PROTOCOL.decode_raw(spec, data)
        assert CODEC.bindings[name].decode(raw) == value
        # The codec's physical values agree with cantools' own scaled decode.
        scaled = _expected_cantools(spec, data)
        for sig in spec.checked_signals:
            if sig.name not in raw:
                continue
            want = scaled[sig.name]
            if sig.kind is SignalKind.CHOICE:
                assert str(want) == sig.to_physical(raw[sig.name])
            else:
                assert float(want) == pytest.approx(
                    float(sig.to_physical(raw[sig.name])), abs=1e-12
                )
        if spec.crc_byte is not None:
            assert raw["counter"] == counter
            assert data[spec.crc_byte] == e2e_crc(spec.frame_id, data, spec.crc_byte)
        for copy, original in spec.redundant_pairs():
            assert raw[copy.name] & copy.mask == ~raw[original.name] & copy.mask

    check()


@pytest.mark.parametrize("name", MESSAGE_NAMES)
def test_round_trip_through_the_validating_decoder(name):
    decoder = FrameDecoder(CODEC, E2EConfig(resync_frames=1, timeout_cycles=None), simulation=True)
    encoder = FrameEncoder(CODEC)

    @SETTINGS
    @given(value=value_strategy(name))
    def check(value):
        frame = encoder.encode(value)
        outcome = decoder.feed(frame, 0.0)
        assert isinstance(outcome, Accepted), outcome
        assert outcome.message == name
        assert outcome.value == value

    check()


def test_examples_cover_every_message():
    for name in MESSAGE_NAMES:
        spec, _ = CODEC.encode(example_value(name), 0 if PROTOCOL.message(name).e2e else None)
        assert spec.name == name


@pytest.mark.parametrize(
    ("value", "match"),
    [
        (VelocityCommand(math.nan, 0.0, Mode.MANUAL, True), "v: nan is not finite"),
        (VelocityCommand(0.0, math.inf, Mode.MANUAL, True), "omega: inf is not finite"),
        (VelocityCommand(3.5, 0.0, Mode.MANUAL, True), r"v: 3.5 is outside \[-3.0, 3.0\] m/s"),
        (VelocityCommand(0.0, -4.01, Mode.MANUAL, True), "omega"),
        (VelocityCommand(0.0, 0.0, "turbo", True), "mode: 'turbo' is not one of"),  # type: ignore[arg-type]
        (VelocityCommand(0.0, 0.0, Mode.MANUAL, "yes"), "drive_enable: expected a bool"),  # type: ignore[arg-type]
        (VelocityCommand("1", 0.0, Mode.MANUAL, True), "v: expected a number"),  # type: ignore[arg-type]
        (Joystick(101, 0, False, False), r"x: 101 is outside \[-100.0, 100.0\]"),
        (Joystick(1.5, 0, False, False), "x: 1.5 is not a multiple"),  # type: ignore[arg-type]
        (DaemonStatus(255, True, Mode.SHARED, StopReason.NONE), "active_policy"),
        (RangeGroup(0, tuple(RangeSegment(i, 4.2, True) for i in range(5))), "range_0: 4.2"),
        (RangeGroup(0, tuple(RangeSegment(i, 1.0, True) for i in range(4))), "carries segments"),
        (RangeGroup(1, tuple(RangeSegment(i, 1.0, True) for i in range(5, 10))), "group 1 is not"),
        (Heartbeat(99, NodeState.BOOT, 0.0), "no heartbeat message for node id 99"),
        ("not a message", "str is not a message value"),
    ],
)
def test_invalid_values_are_refused_before_any_bytes(value, match):
    encoder = FrameEncoder(CODEC)
    with pytest.raises(EncodeError, match=match):
        encoder.encode(value)
    assert encoder.counter("VelocityCommand") == 0  # nothing advanced


def test_counter_rules():
    with pytest.raises(EncodeError, match="needs an alive counter"):
        CODEC.encode(EStopState("released"))  # type: ignore[arg-type]
    with pytest.raises(EncodeError, match="needs an alive counter"):
        CODEC.encode(example_value("Joystick"), 16)
    with pytest.raises(EncodeError, match="carries no alive counter"):
        CODEC.encode(example_value("Battery"), 3)


def test_heartbeat_node_ids_come_from_the_dbc():
    hb = CODEC.heartbeat("Daemon", NodeState.OPERATIONAL, 5.0)
    assert hb.node_id == PROTOCOL.message("HeartbeatDaemon").signals["node_id"].raw_min
    assert CODEC.spec_for(hb).name == "HeartbeatDaemon"
    with pytest.raises(EncodeError, match="no heartbeat for node 'Toaster'"):
        CODEC.heartbeat("Toaster", NodeState.BOOT, 0.0)


def test_encoder_keeps_one_counter_per_message():
    enc = FrameEncoder(CODEC)
    for _ in range(3):
        enc.encode(example_value("Joystick"))
    enc.encode(example_value("EStopState"))
    assert enc.counter("Joystick") == 3
    assert enc.counter("EStopState") == 1
    assert enc.counter("Battery") is None
    frame = enc.encode(example_value("Joystick"), advance=False)
    assert PROTOCOL.decode_raw(PROTOCOL.message("Joystick"), frame.data)["counter"] == 3
    assert enc.counter("Joystick") == 3
    assert not frame.is_extended_id
    assert frame.dlc == 6


def test_values_on_the_raw_grid_survive_exactly():
    # The codec quantises to the DBC resolution: 0.4004 m/s becomes 0.4 (1 mm/s steps).
    spec, data = CODEC.encode(VelocityCommand(0.4004, 0.0, Mode.MANUAL, True), 0)
    value = CODEC.bindings[spec.name].decode(PROTOCOL.decode_raw(spec, data))
    assert value.v == pytest.approx(0.4, abs=1e-12)
