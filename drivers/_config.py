"""Strict construction of the driver's frozen config dataclasses from plain mappings.

python-can's constructors swallow unknown keyword arguments, so a misspelt option is
silently ignored; ours refuse unknown keys and values of the wrong type, and every error
names the source (file) and the key.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

from .errors import DriverConfigError

T = TypeVar("T")


def from_mapping(cls: type[T], data: object, source: str) -> T:
    """Build the dataclass ``cls`` from ``data``.

    Nested dataclass fields accept a mapping (checked the same way), tuple fields accept a
    list, float fields accept an int.

    Raises:
        DriverConfigError: ``data`` is not a mapping, has an unknown key, a value of the
            wrong type, or fails the dataclass's own validation.
    """
    if not isinstance(data, Mapping):
        raise DriverConfigError(f"{source}: expected a mapping, got {type(data).__name__}")
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(str(k) for k in data if k not in fields)
    if unknown:
        raise DriverConfigError(
            f"{source}: unknown key(s) {', '.join(map(repr, unknown))}; "
            f"valid keys are {sorted(fields)}"
        )
    hints = typing.get_type_hints(cls)
    kwargs = {key: _convert(value, hints[key], f"{source}: {key}") for key, value in data.items()}
    try:
        return cls(**kwargs)
    except DriverConfigError as err:
        raise DriverConfigError(f"{source}: {err}") from err


def _convert(value: object, hint: Any, where: str) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, where)
            except DriverConfigError as err:
                errors.append(str(err))
        raise DriverConfigError(errors[0] if len(errors) == 1 else f"{where}: got {value!r}")
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise DriverConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:  # tuple[X, ...]
            items = [args[0]] * len(value)
        elif args:  # a fixed-length tuple[X, Y]
            if len(args) != len(value):
                raise DriverConfigError(f"{where}: expected {len(args)} items, got {value!r}")
            items = list(args)
        else:
            items = [Any] * len(value)
        return tuple(
            _convert(v, t, f"{where}[{i}]")
            for i, (v, t) in enumerate(zip(value, items, strict=True))
        )
    if hint is Any:
        return value
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        if isinstance(value, hint):
            return value
        return from_mapping(hint, value, where)
    if hint is bool:
        if not isinstance(value, bool):
            raise DriverConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise DriverConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise DriverConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise DriverConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if isinstance(hint, type) and isinstance(value, hint):
        return value
    raise DriverConfigError(f"{where}: cannot use {value!r} here (expected {hint})")
