"""The bus factory: a typed, frozen bus configuration turned into a python-can bus.

``socketcan`` on the chair, ``virtual`` in tests, any other python-can interface by name
(python-can's own ``name -> (module, class)`` registry, imported only when chosen).
Unlike ``can.Bus(**kwargs)``, which silently swallows a misspelt option and also reads
defaults from environment variables and ``~/.canrc``, :class:`BusConfig` refuses
unknown keys, and interface-specific ``options`` are checked against the chosen
backend's constructor before it is called.

On SocketCAN the bitrate belongs to the link (``ip link set can0 type can bitrate
500000``, done by a privileged oneshot unit); python-can ignores it there and so do we.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Mapping
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Self

import can
import can.interfaces

from ._config import from_mapping
from .errors import BusOpenError, DriverConfigError

#: Interfaces that take the bitrate from somewhere else (the link, or nowhere).
_NO_BITRATE = frozenset({"socketcan", "virtual"})
#: Keys of BusConfig that must not be smuggled in through ``options``.
_FIRST_CLASS = frozenset(
    {"interface", "channel", "bitrate", "can_filters", "receive_own_messages", "filters"}
)
OptionValue = str | int | float | bool


@dataclass(frozen=True)
class CanFilter:
    """One acceptance filter: a frame passes when ``id & can_mask == can_id & can_mask``."""

    can_id: int
    """Identifier to match."""
    can_mask: int = 0x7FF
    """Bits of the identifier that must match."""
    extended: bool = False
    """Match extended (29-bit) instead of standard (11-bit) identifiers."""

    def __post_init__(self) -> None:
        limit = 0x1FFFFFFF if self.extended else 0x7FF
        for name, value in (("can_id", self.can_id), ("can_mask", self.can_mask)):
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= limit:
                raise DriverConfigError(
                    f"filter {name} must be an integer in 0..0x{limit:X}, got {value!r}"
                )

    def as_python_can(self) -> dict[str, Any]:
        """The filter in python-can's dictionary form."""
        return {"can_id": self.can_id, "can_mask": self.can_mask, "extended": self.extended}


@dataclass(frozen=True)
class BusConfig:
    """Which CAN bus to open and how."""

    interface: str = "socketcan"
    """python-can interface name: ``socketcan`` on the chair, ``virtual`` in tests."""
    channel: str = "can0"
    """Interface channel: ``can0`` / ``vcan0`` for SocketCAN, any name for ``virtual``."""
    bitrate: int = 500_000
    """Bit rate in bit/s (the DBC's Baudrate; ignored by SocketCAN, set on the link)."""
    filters: tuple[CanFilter, ...] = ()
    """Acceptance filters (empty: receive everything). On SocketCAN they run in the kernel."""
    receive_own_messages: bool = False
    """Also receive the frames this bus sends."""
    options: tuple[tuple[str, OptionValue], ...] = ()
    """Further keyword arguments for the interface's python-can class, checked against
    its constructor (e.g. ``rx_queue_size`` for ``virtual``)."""

    def __post_init__(self) -> None:
        if self.interface not in can.interfaces.VALID_INTERFACES:
            raise DriverConfigError(
                f"bus.interface: unknown interface {self.interface!r}; valid interfaces are "
                f"{', '.join(sorted(can.interfaces.VALID_INTERFACES))}"
            )
        if not self.channel:
            raise DriverConfigError("bus.channel must not be empty")
        if (
            isinstance(self.bitrate, bool)
            or not isinstance(self.bitrate, int)
            or not (10_000 <= self.bitrate <= 1_000_000)
        ):
            raise DriverConfigError(
                "bus.bitrate must be an integer in 10000..1000000 (classic CAN), "
                f"got {self.bitrate!r}"
            )
        names = [k for k, _ in self.options]
        if len(set(names)) != len(names):
            raise DriverConfigError(f"bus.options: repeated keys in {names}")
        smuggled = sorted(set(names) & _FIRST_CLASS)
        if smuggled:
            raise DriverConfigError(
                f"bus.options: {smuggled} are bus settings of their own, not options"
            )

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "<bus>") -> BusConfig:
        """Build from a config mapping (``options`` may be a mapping); unknown keys refused."""
        if isinstance(data, Mapping) and isinstance(data.get("options"), Mapping):
            data = {**data, "options": [list(kv) for kv in data["options"].items()]}
        if isinstance(data, Mapping) and isinstance(data.get("options"), list):
            options = data["options"]
            for i, item in enumerate(options):
                if not (
                    isinstance(item, list | tuple)
                    and len(item) == 2
                    and isinstance(item[0], str)
                    and isinstance(item[1], str | int | float | bool)
                ):
                    raise DriverConfigError(
                        f"{source}: options[{i}]: expected name: scalar value, got {item!r}"
                    )
            data = {**data, "options": tuple(tuple(item) for item in options)}
        return from_mapping(cls, data, source)

    @property
    def is_virtual(self) -> bool:
        """True for python-can's in-process ``virtual`` interface."""
        return self.interface == "virtual"


def backend_class(interface: str) -> type[can.BusABC]:
    """Import and return python-can's bus class for ``interface``.

    Raises:
        DriverConfigError: unknown interface (the message lists the valid ones).
        BusOpenError: the backend cannot be imported here (missing driver library).
    """
    try:
        module_name, class_name = can.interfaces.BACKENDS[interface]
    except KeyError:
        raise DriverConfigError(
            f"unknown interface {interface!r}; valid interfaces are "
            f"{', '.join(sorted(can.interfaces.VALID_INTERFACES))}"
        ) from None
    try:
        module = importlib.import_module(module_name)
    except Exception as err:  # vendor backends fail with OSError, ImportError, ...
        raise BusOpenError(f"interface {interface!r} is not usable here: {err}") from err
    cls: type[can.BusABC] = getattr(module, class_name)
    return cls


def check_options(interface: str, options: Mapping[str, object]) -> None:
    """Refuse options the interface's constructor does not take.

    Raises:
        DriverConfigError: an option is unknown; the message lists the valid ones.
    """
    if not options:
        return
    params = inspect.signature(backend_class(interface).__init__).parameters
    valid = sorted(
        name
        for name, p in params.items()
        if name != "self"
        and p.kind not in (inspect.Parameter.VAR_KEYWORD, inspect.Parameter.VAR_POSITIONAL)
        and name not in _FIRST_CLASS
    )
    unknown = sorted(set(options) - set(valid))
    if unknown:
        raise DriverConfigError(
            f"bus.options: {interface!r} has no option(s) {unknown}; its options are {valid}"
        )


class CanBus:
    """An open python-can bus built from a :class:`BusConfig` (a context manager).

    ``bus`` is the python-can object; receivers, writers and the logging functions
    accept either this wrapper or a python-can bus.
    """

    def __init__(self, config: BusConfig) -> None:
        """Open the bus described by ``config``.

        Raises:
            DriverConfigError: an option does not exist for the interface.
            BusOpenError: python-can cannot open the bus.
        """
        self.config = config
        options = dict(config.options)
        check_options(config.interface, options)
        cls = backend_class(config.interface)
        kwargs: dict[str, Any] = {
            "channel": config.channel,
            "receive_own_messages": config.receive_own_messages,
            "can_filters": [f.as_python_can() for f in config.filters] or None,
            **options,
        }
        if config.interface not in _NO_BITRATE:
            kwargs["bitrate"] = config.bitrate
        try:
            self.bus: can.BusABC = cls(**kwargs)
        except (can.CanError, OSError, ValueError) as err:
            raise BusOpenError(
                f"cannot open {config.interface} channel {config.channel!r}: {err}"
            ) from err
        self._closed = False

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._closed

    def close(self) -> None:
        """Shut the bus down (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self.bus.shutdown()

    def __enter__(self) -> Self:
        """Return self."""
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        """Close."""
        self.close()


def open_bus(config: BusConfig) -> CanBus:
    """Open the bus described by ``config`` (see :class:`CanBus`)."""
    return CanBus(config)


def as_can_bus(bus: CanBus | can.BusABC) -> can.BusABC:
    """The python-can bus behind ``bus``."""
    if isinstance(bus, CanBus):
        return bus.bus
    if isinstance(bus, can.BusABC):
        return bus
    raise TypeError(f"expected a CanBus or a python-can bus, got {type(bus).__name__}")
