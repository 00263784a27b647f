"""Typed values <-> frame payloads, driven entirely by the DBC.

A :class:`Codec` binds every DBC message to its value type in
:mod:`paretochair.drivers.messages` once, at construction, and refuses a DBC whose
signals do not match the type's fields (name, kind, value-table names). Decoding here
assumes the raw values were already validated (see :mod:`paretochair.drivers.decoder`);
encoding validates every value against the DBC and raises
:class:`~paretochair.drivers.errors.EncodeError` before producing any bytes.

Measured on this machine, cantools' own decode takes about 2-3 us per frame, so the
driver uses it directly (``scaling=False``) and does the range check and scaling from
the per-signal constants derived from the DBC at load time (``bench/bench_drivers.py``).
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Callable, Mapping
from enum import StrEnum
from types import MappingProxyType
from typing import Any

from .e2e import e2e_crc
from .errors import EncodeError, ProtocolError
from .messages import PLAIN_TYPES, Heartbeat, MessageValue, RangeGroup, RangeSegment
from .protocol import (
    COUNTER_SIGNAL,
    CRC_SIGNAL,
    MessageSpec,
    Protocol,
    SignalKind,
    SignalSpec,
    default_protocol,
    segment_index,
)

RawValues = dict[str, int]


class MessageBinding:
    """Base of the per-message converters between raw signal values and a typed value."""

    def __init__(self, spec: MessageSpec, value_type: type) -> None:
        """Bind ``spec`` to ``value_type``."""
        self.spec = spec
        self.value_type = value_type

    def decode(self, raw: RawValues) -> Any:  # pragma: no cover - abstract
        """Typed value of validated raw signal values."""
        raise NotImplementedError

    def to_raw(self, value: Any) -> RawValues:  # pragma: no cover - abstract
        """Raw payload (and multiplexer) values of ``value``, validated against the DBC."""
        raise NotImplementedError


class PlainBinding(MessageBinding):
    """A dataclass whose fields are exactly the message's payload signals."""

    def __init__(self, spec: MessageSpec, value_type: type, source: str) -> None:
        """Match the fields of ``value_type`` with the payload signals of ``spec``."""
        super().__init__(spec, value_type)
        if spec.multiplexer is not None:
            raise ProtocolError(
                f"{source}: message {spec.name}: a plain type cannot be multiplexed"
            )
        hints = typing.get_type_hints(value_type)
        fields = [f.name for f in dataclasses.fields(value_type)]
        signals = {s.name: s for s in spec.payload_signals()}
        if set(fields) != set(signals):
            raise ProtocolError(
                f"{source}: message {spec.name}: payload signals {sorted(signals)} do not match "
                f"the fields of {value_type.__name__} {sorted(fields)}"
            )
        self._fields: list[tuple[str, SignalSpec, Callable[[int], Any]]] = []
        for name in fields:
            sig = signals[name]
            self._fields.append((name, sig, _decoder_for(sig, hints[name], source)))

    def decode(self, raw: RawValues) -> Any:
        """Typed value of validated raw signal values."""
        return self.value_type(**{name: conv(raw[name]) for name, _, conv in self._fields})

    def to_raw(self, value: Any) -> RawValues:
        """Raw payload values of ``value``, validated against the DBC."""
        return {name: sig.to_raw(getattr(value, name)) for name, sig, _ in self._fields}


class RangeBinding(MessageBinding):
    """``Ranges``: a multiplexed frame of ``range_<i>`` / ``invalid_<i>`` segment pairs."""

    def __init__(self, spec: MessageSpec, source: str) -> None:
        """Find each segment group's ``range_<i>`` / ``invalid_<i>`` pairs in ``spec``."""
        super().__init__(spec, RangeGroup)
        if spec.multiplexer is None:
            raise ProtocolError(f"{source}: message {spec.name}: needs a segment-group multiplexer")
        self._mux: str = spec.multiplexer
        self.groups: dict[int, list[tuple[int, SignalSpec, SignalSpec]]] = {}
        for group in sorted(spec.mux_values):
            pairs: dict[int, dict[str, SignalSpec]] = {}
            for sig in spec.payload_signals(group):
                parsed = segment_index(sig.name)
                if parsed is None:
                    raise ProtocolError(
                        f"{source}: signal {spec.name}.{sig.name}: expected range_<i> "
                        "or invalid_<i>"
                    )
                role, index = parsed
                pairs.setdefault(index, {})[role] = sig
            segments = []
            for index in sorted(pairs):
                pair = pairs[index]
                if set(pair) != {"range", "invalid"}:
                    raise ProtocolError(
                        f"{source}: message {spec.name} group {group}: segment {index} needs "
                        "both range_<i> and invalid_<i>"
                    )
                if pair["range"].kind is not SignalKind.FLOAT or pair["invalid"].kind is not (
                    SignalKind.BOOL
                ):
                    raise ProtocolError(
                        f"{source}: message {spec.name} segment {index}: range must be scaled, "
                        "invalid a single bit"
                    )
                segments.append((index, pair["range"], pair["invalid"]))
            self.groups[group] = segments

    def decode(self, raw: RawValues) -> RangeGroup:
        """The segment group carried by validated raw values."""
        group = raw[self._mux]
        return RangeGroup(
            group=group,
            segments=tuple(
                RangeSegment(
                    index=index,
                    distance=raw[r.name] * r.scale + r.offset,
                    valid=raw[inv.name] == 0,
                )
                for index, r, inv in self.groups[group]
            ),
        )

    def to_raw(self, value: RangeGroup) -> RawValues:
        """Raw values of a segment group, validated against the DBC."""
        segments = self.groups.get(value.group)
        if segments is None:
            raise EncodeError(
                f"{self.spec.name}: segment group {value.group} is not defined; "
                f"groups are {sorted(self.groups)}"
            )
        want = [index for index, _, _ in segments]
        got = [s.index for s in value.segments]
        if got != want:
            raise EncodeError(
                f"{self.spec.name}: group {value.group} carries segments {want}, got {got}"
            )
        raw: RawValues = {self._mux: value.group}
        for seg, (_, r, inv) in zip(value.segments, segments, strict=True):
            if not isinstance(seg.valid, bool):
                raise EncodeError(f"{self.spec.name}.{inv.name}: valid must be a bool")
            raw[r.name] = r.to_raw(seg.distance)
            raw[inv.name] = 0 if seg.valid else 1
        return raw


def _decoder_for(sig: SignalSpec, hint: Any, source: str) -> Callable[[int], Any]:
    """Converter raw -> field value, checking that the field's type fits the signal."""
    where = f"{source}: signal {sig.message}.{sig.name}"
    if isinstance(hint, type) and issubclass(hint, StrEnum):
        if sig.kind is not SignalKind.CHOICE:
            raise ProtocolError(f"{where}: field is an enum but the signal has no value table")
        names = set(sig.choices.values())
        members = {m.value for m in hint}
        if names != members:
            raise ProtocolError(
                f"{where}: value table {sorted(names)} differs from "
                f"{hint.__name__} {sorted(members)}"
            )
        table = {raw: hint(name) for raw, name in sig.choices.items()}
        return table.__getitem__
    expected = {bool: SignalKind.BOOL, int: SignalKind.INT, float: SignalKind.FLOAT}.get(hint)
    if expected is None or sig.kind is not expected:
        raise ProtocolError(f"{where}: a {sig.kind} signal cannot fill a field of type {hint}")
    return sig.to_physical


class Codec:
    """Every message of a :class:`Protocol` bound to its typed value."""

    def __init__(self, protocol: Protocol | None = None) -> None:
        """Bind every message of ``protocol`` (default: the shipped ``chair.dbc``).

        Raises:
            ProtocolError: a message has no value type, or its signals do not match it.
        """
        self.protocol = protocol if protocol is not None else default_protocol()
        source = self.protocol.source
        bindings: dict[str, MessageBinding] = {}
        self._heartbeats: dict[int, MessageSpec] = {}
        self._heartbeat_by_node: dict[str, MessageSpec] = {}
        self._by_type: dict[type, MessageSpec] = {}
        for spec in self.protocol.messages.values():
            binding = self._bind(spec, source)
            bindings[spec.name] = binding
            if binding.value_type is Heartbeat:
                node_id = spec.signals["node_id"]
                if node_id.raw_min != node_id.raw_max:
                    raise ProtocolError(
                        f"{source}: signal {spec.name}.node_id: range must fix the node id"
                    )
                if len(spec.senders) != 1:
                    raise ProtocolError(f"{source}: message {spec.name}: one sender per heartbeat")
                self._heartbeats[node_id.raw_min] = spec
                self._heartbeat_by_node[spec.senders[0]] = spec
            elif binding.value_type in self._by_type:
                raise ProtocolError(
                    f"{source}: two messages decode to {binding.value_type.__name__}"
                )
            else:
                self._by_type[binding.value_type] = spec
        self.bindings: Mapping[str, MessageBinding] = MappingProxyType(bindings)

    @staticmethod
    def _bind(spec: MessageSpec, source: str) -> MessageBinding:
        if spec.name == RangeGroup.MESSAGE:
            return RangeBinding(spec, source)
        if spec.name.startswith(Heartbeat.MESSAGE_PREFIX):
            return PlainBinding(spec, Heartbeat, source)
        value_type = PLAIN_TYPES.get(spec.name)
        if value_type is None:
            raise ProtocolError(
                f"{source}: message {spec.name} has no value type in paretochair.drivers.messages"
            )
        return PlainBinding(spec, value_type, source)

    # ----------------------------------------------------------------- lookups

    def spec_for(self, value: MessageValue) -> MessageSpec:
        """The message that carries ``value`` (a heartbeat: by its node id)."""
        if isinstance(value, Heartbeat):
            spec = self._heartbeats.get(value.node_id)
            if spec is None:
                raise EncodeError(
                    f"no heartbeat message for node id {value.node_id}; "
                    f"node ids are {sorted(self._heartbeats)}"
                )
            return spec
        spec = self._by_type.get(type(value))
        if spec is None:
            raise EncodeError(f"{type(value).__name__} is not a message value of this protocol")
        return spec

    @property
    def heartbeat_nodes(self) -> tuple[str, ...]:
        """Names of the nodes that have a heartbeat message."""
        return tuple(sorted(self._heartbeat_by_node))

    def heartbeat(self, node: str, state: Any, uptime: float) -> Heartbeat:
        """The heartbeat value of ``node`` (its node id taken from the DBC).

        Raises:
            EncodeError: ``node`` has no heartbeat message.
        """
        spec = self._heartbeat_by_node.get(node)
        if spec is None:
            raise EncodeError(
                f"no heartbeat for node {node!r}; nodes are {list(self.heartbeat_nodes)}"
            )
        return Heartbeat(node_id=spec.signals["node_id"].raw_min, state=state, uptime=uptime)

    # ----------------------------------------------------------------- encoding

    def encode(self, value: MessageValue, counter: int | None = None) -> tuple[MessageSpec, bytes]:
        """The payload of ``value``, with redundant copies, counter and CRC filled in.

        Args:
            value: A message value.
            counter: The alive counter (E2E messages only; required there).

        Raises:
            EncodeError: a field is out of range, not finite, of the wrong type, or the
                counter is missing/out of range; no bytes are produced.
        """
        spec = self.spec_for(value)
        raw = self.bindings[spec.name].to_raw(value)
        return spec, self.pack(spec, raw, counter)

    def pack(self, spec: MessageSpec, raw: Mapping[str, int], counter: int | None = None) -> bytes:
        """Payload from raw payload values: fills redundant copies, counter and CRC."""
        values = dict(raw)
        for copy, original in spec.redundant_pairs():
            values[copy.name] = _as_raw_int(~values[original.name] & copy.mask, copy)
        if spec.e2e:
            if counter is None or not 0 <= counter <= spec.signals[COUNTER_SIGNAL].raw_max:
                raise EncodeError(f"{spec.name}: needs an alive counter in 0..15, got {counter!r}")
            values[COUNTER_SIGNAL] = counter
            values[CRC_SIGNAL] = 0
        elif counter is not None:
            raise EncodeError(f"{spec.name}: carries no alive counter")
        data = self.protocol.pack(spec, values)
        if spec.crc_byte is not None:
            data[spec.crc_byte] = e2e_crc(spec.frame_id, data, spec.crc_byte)
        return bytes(data)


def _as_raw_int(bits: int, sig: SignalSpec) -> int:
    """Interpret ``bits`` (the signal's width) as the raw integer cantools expects."""
    if sig.is_signed and bits >= 1 << (sig.length - 1):
        return bits - (1 << sig.length)
    return bits
