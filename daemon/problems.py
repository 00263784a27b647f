"""The problems ``paretochair evolve`` knows: the composition root fills the registry.

``policies/evolve`` cannot import ``sim/`` (the layer contract), so the problems of every
layer are registered here, each with a factory that imports its module only when the
problem is chosen, and with its fixed hypervolume reference point (minimisation form):

- ``zdt1``: (1.1, 1.1), the usual choice just beyond the front's nadir (1, 1);
- ``dtlz2``: (1.1, 1.1, 1.1), likewise for the unit sphere's octant.
"""

from __future__ import annotations

import numpy as np

from ..policies.evolve.problem import Problem
from ..policies.evolve.registry import ProblemEntry, ProblemOptions, ProblemRegistry


def _zdt1(options: ProblemOptions) -> Problem:
    from ..policies.evolve.testproblems import ZDT1  # noqa: PLC0415 - imported when chosen

    return ZDT1()


def _dtlz2(options: ProblemOptions) -> Problem:
    from ..policies.evolve.testproblems import DTLZ2  # noqa: PLC0415 - imported when chosen

    return DTLZ2()


def default_registry() -> ProblemRegistry:
    """Every problem shipped with paretochair."""
    registry = ProblemRegistry()
    registry.register(
        ProblemEntry(
            name="zdt1",
            summary="ZDT1 benchmark (30 variables, 2 objectives)",
            build=_zdt1,
            reference_point=lambda problem: np.full(2, 1.1),
        )
    )
    registry.register(
        ProblemEntry(
            name="dtlz2",
            summary="DTLZ2 benchmark (12 variables, 3 objectives)",
            build=_dtlz2,
            reference_point=lambda problem: np.full(3, 1.1),
        )
    )
    return registry
