"""Side memory: what passed out of the laser's view stays beside the chair for a while.

The laser sees the half-plane ahead of its mount; the strip beside the chair between the
axle and the mount is never in view. A post the chair is passing is there — and a chair
that turns towards it would hit it blind.

Everything that leaves the field of view crosses its edge, the outer edge of the first or
the last segment. :class:`SideMemory` keeps, for every range frame, the point at each
outer edge bearing at that segment's range (worst case: wherever in the window the
nearest return was, something may be that close at the edge), in the odometry frame,
until the chair has driven ``path`` metres since. The points now out of view join the
zone check, moved with the odometry: the chair may drive on past the post, but not turn
into it.

Nothing is forgotten with time alone (issue #9, E1): odometry drifts with the distance
driven, not with the clock, and a post beside a chair that stands — or creeps, held and
released by the zones tick after tick — is still there. A time limit once let the chair
forget a pillar's corner beside it after 30 s of creeping and then creep into it. So that
a chair standing for hours keeps a bounded memory, a point within ``MERGE`` of one kept
for the same edge is not kept again.

Only the two edge points per frame are kept, not the whole window: a window's worst-case
arc lies in front of every flat surface it sees, and remembering whole arcs would wall
the chair in with points that are not there.

An edge point is a worst case: the window's nearest return may have been anywhere in it.
While a kept point is back in view (the chair turned), the laser looks at it again, and a
valid reading of its window beyond it (by ``REFUTE_MARGIN`` plus the odometry's drift
since) means nothing is there: the point is dropped. Out of view again it would otherwise
stand beside the chair as a phantom — one such point, left by a turn on the spot, held a
policy driving along a corridor for good (issue #9, E1: the demo's balanced phase wedged
behind a point at the footprint's edge that the laser had seen to be 1 m clear). A real
obstacle is never dropped this way: the laser, which the zones trust in view anyway, sees
it there, and what leaves the view again is kept again at the edge it crosses.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from .retrace import Pose
from .zones import SegmentWindow, View, columns

FloatArray = npt.NDArray[np.float64]

#: A new edge point this close to one already kept for the same edge is not kept again, m.
MERGE = 0.01
#: A kept point back in view is dropped when its window reads this much beyond it, m
#: (plus the odometry's drift over the path driven since the point was kept).
REFUTE_MARGIN = 0.03


def to_frame(points: FloatArray, pose: Pose) -> FloatArray:
    """Odometry-frame ``points`` (N, 2) in the chair frame at ``pose``."""
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    dx, dy = points[:, 0] - pose.x, points[:, 1] - pose.y
    return columns(c * dx + s * dy, -s * dx + c * dy)


class SideMemory:
    """See the module docstring.

    Args:
        windows: Every segment's window (the first and last carry the field of view's edges).
        view: The laser's field of view.
        path: Points are forgotten once the chair drove this far since, m.
        reach: Points farther than this from the chair are of no interest, m.
        odometry_error: The odometry's drift per metre driven (a kept point's position
            is that uncertain), for dropping the points the laser sees past.
    """

    def __init__(
        self,
        windows: tuple[SegmentWindow, ...],
        view: View,
        *,
        path: float,
        reach: float,
        odometry_error: float = 0.1,
    ) -> None:
        self._lows = np.array([w.low for w in windows])
        self._highs = np.array([w.high for w in windows])
        self._drift = odometry_error
        self._edges = (
            (windows[0].index, windows[0].low),
            (windows[-1].index, windows[-1].high),
        )
        self._view = view
        self._path = path
        self._reach = reach
        self._last: float | None = None
        # one row per kept point, oldest first: x, y (odometry frame), segment, path when seen
        self._kept = np.zeros((0, 4))
        # the kept points in the chair frame at a pose, and their distances from the chair:
        # asked for twice a tick at the same pose (the zone check's points, the nearest)
        self._local: tuple[Pose, FloatArray, FloatArray, FloatArray] | None = None

    def takes(self, stamp: float) -> bool:
        """A range frame stamped ``stamp`` is new to the memory (:meth:`observe` uses it)."""
        return self._path > 0.0 and (self._last is None or stamp > self._last)

    def observe(self, stamp: float, pose: Pose, path: float, ranges: FloatArray) -> None:
        """A new range frame taken at ``pose`` (ranges per segment: inf free, nan invalid)."""
        if not self.takes(stamp):
            return
        self._last = stamp
        mx, my = self._view.mount
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        new = []
        for segment, bearing in self._edges:
            d = float(ranges[segment])
            if not math.isfinite(d):
                continue
            lx, ly = mx + d * math.cos(bearing), my + d * math.sin(bearing)
            x, y = pose.x + c * lx - s * ly, pose.y + s * lx + c * ly
            if not self._kept_near(x, y, segment):
                new.append((x, y, float(segment), path))
        if new:
            self._kept = np.vstack([self._kept, new])
        self._refute(pose, path, ranges)
        kept = self._kept
        if len(kept) and kept[0, 3] < path - self._path:  # oldest first: a cheap test
            self._kept = kept[kept[:, 3] >= path - self._path]

    def __len__(self) -> int:
        """Points kept."""
        return len(self._kept)

    def _kept_near(self, x: float, y: float, segment: int) -> bool:
        """A point within ``MERGE`` of (x, y) is kept for ``segment``'s edge already."""
        kept = self._kept
        if not len(kept):
            return False
        dx, dy = kept[:, 0] - x, kept[:, 1] - y
        near = (dx * dx + dy * dy <= MERGE * MERGE) & (kept[:, 2] == segment)
        return bool(near.any())

    def _refute(self, pose: Pose, path: float, ranges: FloatArray) -> None:
        """Drop the kept points in view whose window's reading lies beyond them."""
        kept = self._kept
        if not len(kept):
            return
        local = to_frame(kept[:, :2], pose)
        lx, ly = local[:, 0] - self._view.mount[0], local[:, 1] - self._view.mount[1]
        bearing, dist = np.arctan2(ly, lx), np.hypot(lx, ly)
        inside = (bearing >= self._lows[0]) & (bearing <= self._highs[-1])
        inside &= dist <= self._view.range
        if not inside.any():
            return
        window = np.minimum(np.searchsorted(self._highs, bearing), len(self._highs) - 1)
        reading = ranges[window]  # inf: nothing in range; nan (invalid) never refutes
        margin = REFUTE_MARGIN + self._drift * (path - kept[:, 3])
        with np.errstate(invalid="ignore"):
            refuted = inside & (reading > dist + margin)
        if refuted.any():
            self._kept = kept[~refuted]

    def nearest(self, pose: Pose) -> float:
        """Distance from the chair at ``pose`` to the nearest point kept, in view or not, m."""
        if not len(self._kept):
            return math.inf
        _, distance = self._at(pose)
        return float(distance.min())

    def points(self, pose: Pose) -> tuple[FloatArray, FloatArray]:
        """Remembered points now out of view and within reach, in the current chair frame."""
        arr = self._kept
        if not len(arr):
            return np.zeros((0, 2)), np.zeros(0)
        local, distance = self._at(pose)
        keep = ~self._view.sees(local[:, 0], local[:, 1]) & (distance <= self._reach)
        return local[keep], arr[keep, 2]

    def _at(self, pose: Pose) -> tuple[FloatArray, FloatArray]:
        """The kept points in the chair frame at ``pose`` and their distances from it."""
        cached = self._local
        if cached is not None and cached[0] is pose and cached[1] is self._kept:
            return cached[2], cached[3]
        local = to_frame(self._kept[:, :2], pose)
        distance = np.hypot(local[:, 0], local[:, 1])
        self._local = (pose, self._kept, local, distance)
        return local, distance
