"""ε-dominance for the final set: a box ε-Pareto archive that protects the extremes.

Differences below a meaningful resolution should keep no policy (DESIGN.md §3): the
anthrax front otherwise carries dozens of "coin-flipper" controllers that survive on
man-hour differences of 1e-4 h. A problem states its resolution per objective as an
*additive* ε in natural units (:func:`problem_resolution`), fixed before the run
(for an exact model, e.g. 10⁻³ of the range of the constant-action policies; for a noisy
problem at least two standard errors of a mean).

The box archive of Laumanns, Thiele, Deb & Zitzler (2002): in minimisation form, a point
f lies in box b(f) = floor(f / ε) (a fixed grid: origin 0 in natural units). A point
enters unless a member's box dominates its box; members whose boxes its box dominates
leave; of two points in one box the one that dominates stays, else the one nearer the
box's lower corner (in units of ε), else the older. So the archive holds at most one
point per box and every point offered is ε-dominated by a member. The points that are
best in an objective among all feasible points offered are kept as well (the protected
extremes: for anthrax always-declare and never-declare), even when a box rule would
have dropped them.

The ε-archive is built from the exact archive when a run ends; the exact archive stays
what hypervolume, stagnation and the benches measure. An ε-archive's hypervolume is not
monotone in ε (nor over a run), so nothing may assume it is.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray, IntArray
from ..errors import EvolutionError
from .dominance import constrained_ranks
from .problem import Problem


def problem_resolution(problem: Problem) -> FloatArray | None:
    """The problem's ε per objective in natural units (its ``resolution``), if it states one."""
    value = getattr(problem, "resolution", None)
    if value is None:
        return None
    eps = np.asarray(value, dtype=np.float64)
    if eps.shape != (len(problem.objectives),) or not np.all(np.isfinite(eps)) or np.any(eps <= 0):
        raise EvolutionError(
            f"problem {problem.name!r}: its resolution must be {len(problem.objectives)} "
            f"finite values > 0, got {value!r}"
        )
    return eps


def _box(f: FloatArray, eps: FloatArray) -> FloatArray:
    return np.floor(f / eps)


class EpsilonArchive:
    """A box ε-Pareto archive over points in minimisation form (module docstring).

    The members' points and boxes are kept as arrays, so that an offer compares a box
    with every member's at once: the exact archive of a 50,000-evaluation anthrax run
    offers thousands of points, and a member-by-member loop took most of the run.
    """

    def __init__(self, epsilon: npt.ArrayLike) -> None:
        """An empty archive with additive ``epsilon`` (M,) > 0, in minimisation-form units."""
        self.epsilon = np.asarray(epsilon, dtype=np.float64).copy()
        if (
            self.epsilon.ndim != 1
            or not np.all(self.epsilon > 0)
            or not np.all(np.isfinite(self.epsilon))
        ):
            raise EvolutionError(f"epsilon must be finite values > 0, got {epsilon!r}")
        m = self.epsilon.shape[0]
        self._keys: list[int] = []  # in the order the members entered
        self._f = np.zeros((0, m))
        self._boxes = np.zeros((0, m))

    def __len__(self) -> int:
        return len(self._keys)

    @property
    def keys(self) -> list[int]:
        """The keys of the members, in the order they entered."""
        return list(self._keys)

    def offer(self, key: int, f: npt.ArrayLike) -> bool:
        """Offer the point ``f`` (feasible, minimisation form) under ``key``; True if it entered."""
        point = np.asarray(f, dtype=np.float64)
        box = _box(point, self.epsilon)
        boxes = self._boxes
        below, above = boxes <= box, boxes >= box
        same = (below & above).all(axis=1)
        if np.any(below.all(axis=1) & ~same):
            return False  # a member's box dominates this one's
        held = np.flatnonzero(same)  # at most one: a box holds one member
        if held.shape[0] and not self._replaces(point, self._f[held[0]], box):
            return False
        # members whose box this one's dominates leave, and so does the one it replaces
        stay = ~above.all(axis=1)
        self._keys = [self._keys[i] for i in np.flatnonzero(stay).tolist()] + [key]
        self._f = np.vstack([self._f[stay], point[None, :]])
        self._boxes = np.vstack([boxes[stay], box[None, :]])
        return True

    def _replaces(self, point: FloatArray, member: FloatArray, box: FloatArray) -> bool:
        """Whether ``point`` should take the box ``member`` holds."""
        if np.all(point <= member) and np.any(point < member):
            return True
        if np.all(member <= point) and np.any(member < point):
            return False
        corner = box * self.epsilon
        ours = math.fsum(((point - corner) / self.epsilon) ** 2)
        theirs = math.fsum(((member - corner) / self.epsilon) ** 2)
        return ours < theirs


def epsilon_set(objectives: FloatArray, violation: FloatArray, epsilon: npt.ArrayLike) -> IntArray:
    """Indices (ascending) of an ε-Pareto set of the points, with the extremes protected.

    The feasible points are offered in index order to an :class:`EpsilonArchive`; the
    feasible point best in each objective (ties: the first of the constrained-non-
    dominated ones) is added if the boxes dropped it. With no feasible point, the
    constrained non-dominated points (least violation) are returned unchanged.

    Args:
        objectives: (n, M) minimisation-form values.
        violation: (n,) total violations.
        epsilon: (M,) additive ε (minimisation-form units are natural units).
    """
    f = np.asarray(objectives, dtype=np.float64)
    cv = np.asarray(violation, dtype=np.float64)
    n = f.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    feasible = np.flatnonzero(cv <= 0.0)
    if feasible.shape[0] == 0:
        return np.flatnonzero(constrained_ranks(f, cv) == 0).astype(np.int64)
    archive = EpsilonArchive(epsilon)
    for i in feasible:
        archive.offer(int(i), f[i])
    keep = set(archive.keys)
    front = feasible[constrained_ranks(f[feasible], cv[feasible]) == 0]
    for j in range(f.shape[1]):
        best = front[f[front, j] == f[front, j].min()]
        keep.add(int(best[0]))
    return np.array(sorted(keep), dtype=np.int64)
