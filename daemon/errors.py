"""The daemon's root exception, and the family of every layer's roots."""

from __future__ import annotations

from ..drivers.errors import DriverError
from ..policies.errors import PolicyError
from ..sim.errors import SimError


class DaemonError(Exception):
    """Root of every error raised by ``paretochair.daemon``."""


class ConfigError(DaemonError, ValueError):
    """A configuration file is invalid; the message names the file and the key."""


#: Every paretochair root exception: what the CLI reports as a clean error message.
ERRORS: tuple[type[Exception], ...] = (DaemonError, PolicyError, DriverError, SimError)
