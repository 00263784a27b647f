"""The external archive: every non-dominated solution found, and its hypervolume.

The archive is unbounded: it keeps each solution that no other solution found so far
dominates (constrained domination, :mod:`~paretochair.policies.evolve.dominance`), drops
the ones a newcomer dominates, and refuses a newcomer that duplicates a member in
objective space (within the engine's duplicate tolerance; the older member stays).

Hypervolume is measured on the archive's *feasible* members, in minimisation form,
against a fixed reference point chosen per problem (the problem registry documents each
one); members that do not dominate the reference point add nothing. moocore computes it
(O(n log n) in 2 and 3 objectives).
"""

from __future__ import annotations

import moocore
import numpy as np
import numpy.typing as npt

from ..errors import EvolutionError
from .dominance import dominated_by, dominates, duplicates

FloatArray = npt.NDArray[np.float64]


class Archive:
    """Non-dominated genomes with their minimisation-form objectives and violations."""

    def __init__(self, n_var: int, n_obj: int, n_con: int, tolerance: float) -> None:
        """An empty archive for genomes of ``n_var`` reals, ``n_obj`` objectives and
        ``n_con`` constraints; ``tolerance`` is the duplicate tolerance."""
        self._x = np.zeros((0, n_var))
        self._f = np.zeros((0, n_obj))
        self._v = np.zeros((0, n_con))
        self._cv = np.zeros(0)
        self._tolerance = tolerance
        self._hv_cache: tuple[bytes, float] | None = None

    @classmethod
    def from_arrays(cls, x: FloatArray, f: FloatArray, v: FloatArray, tolerance: float) -> Archive:
        """An archive holding exactly these members (as saved in a checkpoint)."""
        if not (x.shape[0] == f.shape[0] == v.shape[0]):
            raise EvolutionError("archive arrays disagree in length")
        archive = cls(x.shape[1], f.shape[1], v.shape[1], tolerance)
        archive._x, archive._f, archive._v = x.copy(), f.copy(), v.copy()
        archive._cv = archive._v.sum(axis=1)
        return archive

    def __len__(self) -> int:
        return int(self._x.shape[0])

    @property
    def genomes(self) -> FloatArray:
        """(A, n) member genomes (a copy)."""
        return self._x.copy()

    @property
    def objectives(self) -> FloatArray:
        """(A, M) minimisation-form objectives (a copy)."""
        return self._f.copy()

    @property
    def violations(self) -> FloatArray:
        """(A, C) constraint violations (a copy)."""
        return self._v.copy()

    def add(self, genome: FloatArray, objectives: FloatArray, violations: FloatArray) -> bool:
        """Offer a solution; True if it joined the archive."""
        cv = float(violations.sum())
        if len(self) == 0:
            keep = np.zeros(0, dtype=bool)
        elif cv <= 0.0 and self._cv.max() <= 0.0:
            keep_or_none = self._feasible_offer(objectives)
            if keep_or_none is None:
                return False
            keep = keep_or_none
        else:
            if np.any(dominated_by(objectives, cv, self._f, self._cv)) or np.any(
                duplicates(objectives, cv, self._f, self._cv, self._tolerance)
            ):
                return False
            keep = ~dominates(objectives, cv, self._f, self._cv)
        self._x = np.vstack([self._x[keep], genome[None, :]])
        self._f = np.vstack([self._f[keep], objectives[None, :]])
        self._v = np.vstack([self._v[keep], violations[None, :]])
        self._cv = np.append(self._cv[keep], cv)
        self._hv_cache = None
        return True

    def _feasible_offer(self, objectives: FloatArray) -> npt.NDArray[np.bool_] | None:
        """All feasible (the usual case): one pass over the differences to every member.

        Returns None when a member dominates or duplicates the offer, else the mask of
        the members it does not dominate. Same answers as the general path, faster.
        """
        diff = self._f - objectives
        not_worse = diff <= 0.0  # member <= offer, per objective
        weakly = not_worse.all(axis=1)
        if np.any(weakly):
            rows = diff[weakly]
            if np.any((rows < 0.0).any(axis=1)):
                return None  # a member dominates the offer
        scale = self._tolerance * np.maximum(1.0, np.abs(objectives))
        if np.any((np.abs(diff) <= scale).all(axis=1)):
            return None  # a duplicate
        dominated = (diff >= 0.0).all(axis=1) & (diff > 0.0).any(axis=1)
        keep: npt.NDArray[np.bool_] = np.logical_not(dominated)
        return keep

    def hypervolume(self, reference_point: FloatArray) -> float:
        """Hypervolume of the feasible members against ``reference_point`` (min form)."""
        key = np.asarray(reference_point, dtype=np.float64).tobytes()
        if self._hv_cache is not None and self._hv_cache[0] == key:
            return self._hv_cache[1]
        value = hypervolume(self._f[self._cv <= 0.0], reference_point)
        self._hv_cache = (key, value)
        return value


def hypervolume(objectives: FloatArray, reference_point: FloatArray) -> float:
    """Hypervolume of (n, M) minimisation-form points against ``reference_point``."""
    ref = np.asarray(reference_point, dtype=np.float64)
    if objectives.shape[0] == 0:
        return 0.0
    inside = np.all(objectives < ref, axis=1)
    if not np.any(inside):
        return 0.0
    return float(moocore.hypervolume(objectives[inside], ref=ref))
