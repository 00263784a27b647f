"""The root exception of ``paretochair.sim``."""

from __future__ import annotations


class SimError(Exception):
    """Root of every error raised by ``paretochair.sim``."""


class WorldError(SimError, ValueError):
    """A world file is invalid; the message names the file and the key."""
