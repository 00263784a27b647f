"""Named objectives and constraints, shared by models, problems, sets and the selector."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from .errors import PolicyConfigError

Sense = Literal["min", "max"]
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_\-]*$")


def check_name(kind: str, name: str) -> str:
    """Return ``name`` if it is a usable identifier (letters, digits, ``_``, ``-``)."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise PolicyConfigError(
            f"{kind} name {name!r} must start with a letter and contain only letters, "
            "digits, '_' or '-'"
        )
    return name


@dataclass(frozen=True)
class Objective:
    """One objective of a multi-objective problem."""

    name: str
    """Identifier used in preferences, files and plots, e.g. ``laps``."""
    sense: Sense
    """``max`` if larger is better, ``min`` if smaller is better."""
    unit: str = ""
    """Unit of the value, for display."""
    description: str = ""
    """One sentence on what is measured."""

    def __post_init__(self) -> None:
        check_name("objective", self.name)
        if self.sense not in ("min", "max"):
            raise PolicyConfigError(
                f"objective {self.name!r}: sense must be 'min' or 'max', got {self.sense!r}"
            )

    @property
    def sign(self) -> float:
        """+1 for ``min``, -1 for ``max``: multiply by it to get a value to minimise."""
        return 1.0 if self.sense == "min" else -1.0


@dataclass(frozen=True)
class Constraint:
    """A constraint: its violation is a value >= 0, and 0 means satisfied."""

    name: str
    """Identifier, e.g. ``collisions``."""
    description: str = ""
    """What a violation means, in one sentence."""

    def __post_init__(self) -> None:
        check_name("constraint", self.name)


def signs(objectives: tuple[Objective, ...]) -> npt.NDArray[np.float64]:
    """Vector of :attr:`Objective.sign`, to turn values into minimisation form."""
    return np.array([o.sign for o in objectives], dtype=np.float64)


def check_unique(kind: str, names: list[str]) -> None:
    """Refuse duplicate names in a list of objectives or constraints."""
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise PolicyConfigError(f"duplicate {kind} name {name!r}")
        seen.add(name)


def is_finite_number(x: object) -> bool:
    """True for a real, finite int or float (bools excluded)."""
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
