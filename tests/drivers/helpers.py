"""Shared test helpers: hypothesis strategies drawn from the DBC, unique virtual channels."""

from __future__ import annotations

import itertools
import os
import typing
from collections.abc import Callable
from enum import StrEnum
from typing import Any, TypeVar

import can
from hypothesis import strategies as st

from paretochair.drivers import messages as m
from paretochair.drivers.codec import Codec, PlainBinding, RangeBinding
from paretochair.drivers.messages import RangeGroup, RangeSegment
from paretochair.drivers.protocol import SignalKind, SignalSpec
from paretochair.drivers.receiver import Receiver, Snapshot

T = TypeVar("T")
WAIT = 10.0  # generous bound for frames to cross threads; never a timing assertion

CODEC = Codec()
PROTOCOL = CODEC.protocol
MESSAGE_NAMES = sorted(PROTOCOL.messages)
E2E_NAMES = sorted(n for n, s in PROTOCOL.messages.items() if s.e2e)

_channels = itertools.count()


def unique_channel() -> str:
    """A virtual-bus channel no other test uses (python-can's virtual channels are global)."""
    return f"pytest-{os.getpid()}-{next(_channels)}"


def physical(sig: SignalSpec, raw: int) -> Any:
    """The Python value of a raw value, computed independently of the codec."""
    if sig.kind is SignalKind.BOOL:
        return bool(raw)
    if sig.kind is SignalKind.INT:
        return int(raw * sig.scale + sig.offset)
    return raw * sig.scale + sig.offset


def _field_strategy(sig: SignalSpec, hint: Any) -> st.SearchStrategy[Any]:
    if isinstance(hint, type) and issubclass(hint, StrEnum):
        return st.sampled_from(list(hint))
    return st.integers(sig.raw_min, sig.raw_max).map(lambda r: physical(sig, r))


def _make(cls: Any) -> Callable[[dict[str, Any]], Any]:
    return lambda kw: cls(**kw)


def value_strategy(name: str) -> st.SearchStrategy[Any]:
    """Every valid value of message ``name``, drawn over the DBC's raw ranges."""
    binding = CODEC.bindings[name]
    if isinstance(binding, RangeBinding):
        return st.sampled_from(sorted(binding.groups)).flatmap(_range_group)
    assert isinstance(binding, PlainBinding)
    hints = typing.get_type_hints(binding.value_type)
    spec = PROTOCOL.messages[name]
    fields = {s.name: _field_strategy(s, hints[s.name]) for s in spec.payload_signals()}
    return st.fixed_dictionaries(fields).map(_make(binding.value_type))


def _scaled(sig: SignalSpec) -> Callable[[int], Any]:
    return lambda raw: physical(sig, raw)


def _range_group(group: int) -> st.SearchStrategy[RangeGroup]:
    binding = CODEC.bindings[RangeGroup.MESSAGE]
    assert isinstance(binding, RangeBinding)
    segments = [
        st.builds(
            RangeSegment,
            index=st.just(index),
            distance=st.integers(r.raw_min, r.raw_max).map(_scaled(r)),
            valid=st.booleans(),
        )
        for index, r, _ in binding.groups[group]
    ]
    return st.tuples(*segments).map(lambda segs: RangeGroup(group=group, segments=segs))


def example_value(name: str) -> Any:
    """One deterministic valid value of message ``name``."""
    return _EXAMPLES[name]


def must(value: T | None) -> T:
    """``value``, asserting it is there."""
    assert value is not None
    return value


def wait(
    receiver: Receiver, predicate: Callable[[Snapshot], bool], timeout: float = WAIT
) -> Snapshot:
    """The first snapshot that satisfies ``predicate``; fails the test after ``timeout``."""
    snap = receiver.wait_for(predicate, timeout)
    assert snap is not None, f"condition not reached within {timeout} s"
    return snap


def frame(arbitration_id: int, data: bytes | bytearray | list[int], **kw: Any) -> can.Message:
    """A python-can frame (standard ID unless said otherwise)."""
    data = bytes(data)
    kw.setdefault("is_extended_id", False)
    return can.Message(arbitration_id=arbitration_id, data=data, dlc=len(data), **kw)


def _examples() -> dict[str, Any]:
    out: dict[str, Any] = {
        "EStopState": m.EStopState(m.EStopSwitch.RELEASED),
        "EStopReset": m.EStopReset(),
        "VelocityCommand": m.VelocityCommand(0.4, -0.25, m.Mode.SHARED, True),
        "Joystick": m.Joystick(x=-37, y=85, enable=True, profile=False),
        "Ranges": RangeGroup(0, tuple(RangeSegment(i, 0.5 + i * 0.75, i != 3) for i in range(5))),
        "Odometry": m.Odometry(0.398, -0.251),
        "SimClock": m.SimClock(12.345678),
        "DaemonStatus": m.DaemonStatus(
            3, True, m.Mode.AUTONOMOUS, m.StopReason.NONE, fault_zenoh=True
        ),
        "Battery": m.Battery(87, False),
    }
    for node in CODEC.heartbeat_nodes:
        spec = CODEC.spec_for(CODEC.heartbeat(node, m.NodeState.OPERATIONAL, 1.0))
        out[spec.name] = CODEC.heartbeat(node, m.NodeState.OPERATIONAL, 120.5)
    return out


_EXAMPLES = _examples()
