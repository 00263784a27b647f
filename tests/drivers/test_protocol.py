"""The shipped DBC obeys the protocol's rules, and broken DBCs are refused with clear errors."""

from __future__ import annotations

import ast
import re
from importlib import resources
from pathlib import Path

import pytest

from paretochair.drivers.bus import BusConfig
from paretochair.drivers.codec import Codec
from paretochair.drivers.errors import ProtocolError
from paretochair.drivers.protocol import (
    default_protocol,
    frame_bits,
    load_protocol,
    protocol_from_string,
)

from .helpers import PROTOCOL

DRIVERS_DIR = Path(__file__).resolve().parents[2] / "drivers"

SAFETY = ("EStopState", "EStopReset", "VelocityCommand", "Joystick", "Ranges")
HEARTBEATS = sorted(n for n in PROTOCOL.messages if n.startswith("Heartbeat"))


def test_dbc_is_package_data_and_loads_through_importlib_resources():
    text = resources.files("paretochair.drivers").joinpath("chair.dbc").read_text()
    assert "BO_ 16 EStopState" in text
    assert default_protocol() is default_protocol()  # loaded once


def test_classic_can_standard_ids_and_default_bitrate():
    for spec in PROTOCOL.messages.values():
        assert 0 <= spec.frame_id <= 0x7FF
        assert 1 <= spec.length <= 8
        assert not spec.db_message.is_extended_frame
    assert PROTOCOL.bitrate == 500_000
    assert BusConfig().bitrate == PROTOCOL.bitrate


def test_ids_are_ordered_by_priority():
    ids = {name: spec.frame_id for name, spec in PROTOCOL.messages.items()}
    estop = max(ids["EStopState"], ids["EStopReset"])
    chain = [estop, ids["VelocityCommand"], ids["Joystick"], ids["Ranges"], ids["Odometry"]]
    assert chain == sorted(chain)
    assert len(set(chain)) == len(chain)
    rest = [i for n, i in ids.items() if n not in (*SAFETY, "Odometry")]
    assert ids["Odometry"] < min(rest)


@pytest.mark.parametrize(
    ("name", "period_ms"),
    [
        ("EStopState", 20),
        ("VelocityCommand", 20),
        ("Joystick", 10),
        ("Ranges", 50),
        ("Odometry", 20),
        ("Battery", 1000),
        ("DaemonStatus", 100),
        *((n, 100) for n in HEARTBEATS),
    ],
)
def test_nominal_periods(name, period_ms):
    spec = PROTOCOL.message(name)
    assert spec.cycle_time == pytest.approx(period_ms / 1000)
    assert spec.db_message.dbc.attributes["GenMsgCycleTime"].value == period_ms


@pytest.mark.parametrize("name", sorted(PROTOCOL.messages))
def test_every_message_states_its_period_in_its_comment(name):
    spec = PROTOCOL.message(name)
    ms = round(spec.cycle_time * 1000)
    words = f"{ms} ms" if ms < 1000 else f"{ms // 1000} s"
    assert words in spec.comment, spec.comment
    assert spec.cycle_time > 0


def test_safety_messages_are_e2e_protected_and_guarded():
    for name in SAFETY:
        spec = PROTOCOL.message(name)
        assert spec.e2e
        assert spec.crc_byte == 0
        assert spec.signals["counter"].length == 4
    for name in ("VelocityCommand", "EStopState", "EStopReset"):
        assert PROTOCOL.message(name).replay_guarded
    assert not PROTOCOL.message("Ranges").replay_guarded


def test_joystick_matches_rnet_and_has_redundant_copies():
    spec = PROTOCOL.message("Joystick")
    for axis in ("x", "y"):
        sig = spec.signals[axis]
        assert (sig.minimum, sig.maximum) == (-100, 100)
        assert spec.signals[f"{axis}_inv"].inverted_copy_of == axis
    assert {"enable", "profile"} <= set(spec.signals)


def test_ranges_carry_five_segments_of_four_metres_at_one_centimetre():
    spec = PROTOCOL.message("Ranges")
    assert spec.multiplexer == "segment_group"
    payload = spec.payload_signals(0)
    ranges = [s for s in payload if s.name.startswith("range_")]
    flags = [s for s in payload if s.name.startswith("invalid_")]
    assert len(ranges) == 5
    assert len(flags) == 5
    for sig in ranges:
        assert sig.scale <= 0.01
        assert sig.maximum == 4.0
        assert sig.minimum == 0.0
        assert sig.raw_max * sig.scale == pytest.approx(4.0)


def test_heartbeat_per_node_with_fixed_node_id():
    nodes = {PROTOCOL.message(n).senders[0] for n in HEARTBEATS}
    assert {"EStop", "Joystick", "Ranges", "Motor", "Daemon", "Sim"} <= nodes
    ids = [PROTOCOL.message(n).signals["node_id"].raw_min for n in HEARTBEATS]
    assert len(set(ids)) == len(ids)
    for name in HEARTBEATS:
        spec = PROTOCOL.message(name)
        assert spec.frame_id == 0x700 + spec.signals["node_id"].raw_min


def test_nominal_bus_load_leaves_headroom():
    names = [n for n in PROTOCOL.messages if n != "EStopReset"]
    load = PROTOCOL.nominal_load(names)
    assert load.frames_per_second == pytest.approx(441)
    assert load.fraction < 0.15
    assert frame_bits(8) == 47 + 64 + (34 + 64 - 1) // 4


def _literals(path: Path) -> list[object]:
    tree = ast.parse(path.read_text())
    return [n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)]


def test_no_frame_ids_or_scalings_are_hard_coded_in_the_driver():
    """The DBC is the only place that defines the frames."""
    ids = {s.frame_id for s in PROTOCOL.messages.values()}
    scales = {s.scale for m in PROTOCOL.messages.values() for s in m.signals.values()} - {1.0}
    hex_literal = re.compile(r"\b0[xX][0-9a-fA-F]+\b")
    for path in sorted(DRIVERS_DIR.glob("*.py")):
        if path.name == "health.py":  # linux/can/error.h constants, not our protocol
            continue
        source = path.read_text()
        for token in hex_literal.findall(source):
            assert int(token, 16) not in ids, f"{path.name}: frame id literal {token}"
        floats = {v for v in _literals(path) if isinstance(v, float)}
        assert not floats & scales, f"{path.name}: scale literal {floats & scales}"


# ----------------------------------------------------------------------------- broken DBCs

HEADER = """VERSION ""
NS_ :
BS_:
BU_: A B
"""
ATTRS = """
BA_DEF_ "Baudrate" INT 10000 1000000;
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;
BA_DEF_ BO_ "E2EProtected" ENUM "No","Yes";
BA_DEF_ BO_ "ReplayGuarded" ENUM "No","Yes";
BA_DEF_ SG_ "InvertedCopyOf" STRING ;
BA_DEF_DEF_ "Baudrate" 500000;
BA_DEF_DEF_ "GenMsgCycleTime" 0;
BA_DEF_DEF_ "E2EProtected" "No";
BA_DEF_DEF_ "ReplayGuarded" "No";
BA_DEF_DEF_ "InvertedCopyOf" "";
"""
GOOD_MSG = """BO_ 256 Thing: 3 A
 SG_ crc : 0|8@1+ (1,0) [0|255] "" B
 SG_ counter : 8|4@1+ (1,0) [0|15] "" B
 SG_ a : 12|8@1- (1,0) [-100|100] "" B
 SG_ a_inv : 20|4@1+ (1,0) [0|15] "" B
"""


def _dbc(body: str, extra: str = "") -> str:
    return HEADER + body + ATTRS + 'BA_ "GenMsgCycleTime" BO_ 256 20;\n' + extra


@pytest.mark.parametrize(
    ("body", "extra", "match"),
    [
        (GOOD_MSG.replace("256 Thing: 3", "2147484160 Thing: 3"), "", "not 11-bit"),
        (GOOD_MSG.replace(": 3 A", ": 9 A"), "", "(not a classic CAN frame|valid DBC)"),
        (GOOD_MSG, 'BA_ "E2EProtected" BO_ 256 0;\n', "E2EProtected is No"),
        (
            GOOD_MSG.replace(" SG_ crc : 0|8", " SG_ crcx : 0|8"),
            'BA_ "E2EProtected" BO_ 256 1;\n',
            "needs signals",
        ),
        (
            GOOD_MSG.replace("crc : 0|8", "crc : 4|8").replace("counter : 8|4", "counter : 0|4"),
            'BA_ "E2EProtected" BO_ 256 1;\n',
            "byte-aligned",
        ),
        (
            GOOD_MSG.replace("[-100|100]", "[-200|200]"),
            'BA_ "E2EProtected" BO_ 256 1;\n',
            "does not fit",
        ),
        (
            GOOD_MSG,
            'BA_ "E2EProtected" BO_ 256 1;\nBA_ "InvertedCopyOf" SG_ 256 a_inv "b";\n',
            "names no signal",
        ),
        (
            GOOD_MSG,
            'BA_ "E2EProtected" BO_ 256 1;\nBA_ "InvertedCopyOf" SG_ 256 a_inv "a";\n',
            "width, signedness",
        ),
    ],
)
def test_broken_dbc_is_refused_naming_the_entry(body, extra, match):
    with pytest.raises(ProtocolError, match=match) as info:
        protocol_from_string(_dbc(body, extra), "broken.dbc")
    assert "broken.dbc" in str(info.value)


def test_missing_cycle_time_is_refused():
    text = HEADER + GOOD_MSG + ATTRS + 'BA_ "E2EProtected" BO_ 256 1;\n'
    with pytest.raises(ProtocolError, match="GenMsgCycleTime"):
        protocol_from_string(text, "x.dbc")


def test_good_minimal_dbc_loads_but_a_message_without_a_value_type_is_refused_by_the_codec():
    proto = protocol_from_string(_dbc(GOOD_MSG, 'BA_ "E2EProtected" BO_ 256 1;\n'), "mini.dbc")
    assert proto.message("Thing").e2e
    with pytest.raises(ProtocolError, match="no message 'Nope'"):
        proto.message("Nope")
    with pytest.raises(ProtocolError, match="Thing has no value type"):
        Codec(proto)


def test_unreadable_and_unparsable_files(tmp_path):
    with pytest.raises(ProtocolError, match="cannot read"):
        load_protocol(tmp_path / "missing.dbc")
    bad = tmp_path / "bad.dbc"
    bad.write_text("this is not a dbc\n")
    with pytest.raises(ProtocolError, match=r"bad.dbc"):
        load_protocol(bad)


def _shipped_text() -> str:
    return resources.files("paretochair.drivers").joinpath("chair.dbc").read_text()


def test_codec_refuses_a_dbc_that_drifted_from_the_value_types():
    dropped = _shipped_text().replace(' SG_ profile : 13|1@1+ (1,0) [0|1] "" Daemon,Sim\n', "")
    dropped = dropped.replace('CM_ SG_ 48 profile "Profile button: 1 while pressed.";\n', "")
    with pytest.raises(ProtocolError, match="do not match the fields of Joystick"):
        Codec(protocol_from_string(dropped, "drift.dbc"))
    renamed = _shipped_text().replace('1 "released" 2 "fault"', '1 "free" 2 "fault"')
    with pytest.raises(ProtocolError, match="value table"):
        Codec(protocol_from_string(renamed, "drift.dbc"))
