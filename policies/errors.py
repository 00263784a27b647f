"""The root exception of ``paretochair.policies`` and its specialisations.

Each bottom layer (``policies``, ``drivers``) has its own root because the layer contract
forbids a shared module they could both import; the daemon treats the roots of all
layers as one family (``paretochair.daemon.errors.ERRORS``).
"""

from __future__ import annotations


class PolicyError(Exception):
    """Root of every error raised by ``paretochair.policies``."""


class PolicyConfigError(PolicyError, ValueError):
    """A policy's parameters or shape do not fit its specification."""


class ModelError(PolicyError, ValueError):
    """An MR-POMDP model file is malformed; the message names the file and the entry."""


class ParetoSetError(PolicyError, ValueError):
    """A Pareto set file cannot be read, verified or written; the message says why."""


class SelectionError(PolicyError, ValueError):
    """A preference cannot be applied to a Pareto set (unknown name, out of range, ...)."""


class EvolutionError(PolicyError):
    """The evolution engine was configured or resumed inconsistently."""
