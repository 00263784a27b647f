"""The root exception of ``paretochair.drivers`` and its specialisations.

Each specialised error also inherits the built-in it refines, so callers that do not
know our types still catch them sensibly (python-can's ``CanTimeoutError(CanError,
TimeoutError)`` pattern).
"""

from __future__ import annotations


class DriverError(Exception):
    """Root of every error raised by ``paretochair.drivers``."""


class ProtocolError(DriverError, ValueError):
    """The DBC file is unreadable or breaks a rule of the chair's protocol.

    The message names the file and the offending message or signal.
    """


class DriverConfigError(DriverError, ValueError):
    """A driver configuration (bus, receiver, E2E) is invalid; the message names the key."""


class BusOpenError(DriverError, OSError):
    """python-can could not open the configured bus (no such device, driver missing, ...)."""


class EncodeError(DriverError, ValueError):
    """A value cannot be encoded (NaN, out of range, unknown choice); nothing was sent."""


class CanLogError(DriverError, ValueError):
    """A CAN log file cannot be written, read or replayed as asked."""


class ReplayRefusedError(CanLogError, PermissionError):
    """A replay would put guarded frames (commands, e-stop) on a real bus without permission."""
