"""The root exception of ``paretochair.drivers``."""

from __future__ import annotations


class DriverError(Exception):
    """Root of every error raised by ``paretochair.drivers``."""
