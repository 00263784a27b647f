"""Dead reckoning from odometry, the pose history, and the retrace buffer.

The daemon integrates the motor controller's measured (v, ω) once per command tick
into a pose in an odometry frame (:class:`Odometer`). Two things are kept:

- a short *history* of (time, path length, heading), so that a range reading stamped
  earlier can be aged by the distance driven and the heading turned since its stamp;
- the *retrace buffer*: footprint poses every ``spacing`` metres (or every small turn)
  over the last ``length`` metres of path. The area those footprints cover is known to
  have been free a moment ago: reversing into it is allowed at normal caps, so a chair
  parked facing a wall can always back out the way it came.

Integration is exact for a constant (v, ω) over the tick (arc, not Euler), so a chair
turning on the spot stays on the spot.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .zones import columns

FloatArray = npt.NDArray[np.float64]

#: History kept for ageing readings, s (readings older than this are stale anyway).
HISTORY_S = 2.0


@dataclass(frozen=True, slots=True)
class Pose:
    """A pose in the odometry frame."""

    x: float
    """m."""
    y: float
    """m."""
    theta: float
    """Heading, rad (unwrapped: it keeps counting past ±π)."""


def advance(pose: Pose, v: float, omega: float, dt: float) -> Pose:
    """``pose`` after (v, ω) held for ``dt`` (exact arc)."""
    if abs(omega) < 1e-12:
        step = v * dt
        return Pose(
            pose.x + step * math.cos(pose.theta), pose.y + step * math.sin(pose.theta), pose.theta
        )
    theta = pose.theta + omega * dt
    rho = v / omega
    return Pose(
        pose.x + rho * (math.sin(theta) - math.sin(pose.theta)),
        pose.y - rho * (math.cos(theta) - math.cos(pose.theta)),
        theta,
    )


class Odometer:
    """Integrates odometry; answers "how far since t?" and holds the retrace buffer.

    Args:
        length: Path length the retrace buffer keeps, m.
        spacing: Distance between kept footprints, m.
        turn_spacing: Heading change that also keeps a footprint, rad.
    """

    def __init__(self, length: float, spacing: float, turn_spacing: float) -> None:
        self._length = length
        self._spacing = spacing
        self._turn_spacing = turn_spacing
        self.pose = Pose(0.0, 0.0, 0.0)
        """Current pose in the odometry frame."""
        self.path = 0.0
        """Path length driven since the start (|v| integrated), m."""
        self._time: float | None = None
        self._hist_t: deque[float] = deque()
        self._hist_s: deque[float] = deque()
        self._hist_th: deque[float] = deque()
        self._hist_x: deque[float] = deque()
        self._hist_y: deque[float] = deque()
        # retrace buffer: (x, y, theta, path length when kept)
        self._kept: deque[tuple[float, float, float, float]] = deque()
        self._kept_array: FloatArray | None = None  # (x, y, theta) of _kept, once built
        self._local: tuple[Pose, FloatArray] | None = None  # retrace_poses() at a pose

    @property
    def time(self) -> float | None:
        """Time of the last update (None: never updated)."""
        return self._time

    def update(self, now: float, v: float, omega: float) -> None:
        """Move on to ``now`` with the measured (v, ω) held since the last update."""
        if self._time is not None and now > self._time:
            dt = now - self._time
            self.pose = advance(self.pose, v, omega, dt)
            self.path += abs(v) * dt
        self._time = now
        self._hist_t.append(now)
        self._hist_s.append(self.path)
        self._hist_th.append(self.pose.theta)
        self._hist_x.append(self.pose.x)
        self._hist_y.append(self.pose.y)
        while self._hist_t and self._hist_t[0] < now - HISTORY_S:
            for hist in (self._hist_t, self._hist_s, self._hist_th, self._hist_x, self._hist_y):
                hist.popleft()
        self._keep()

    def _keep(self) -> None:
        p = self.pose
        if self._kept:
            x, y, th, _ = self._kept[-1]
            moved = math.hypot(p.x - x, p.y - y)
            if moved < self._spacing and abs(p.theta - th) < self._turn_spacing:
                return
        self._kept.append((p.x, p.y, p.theta, self.path))
        self._kept_array = None
        while self._kept and self.path - self._kept[0][3] > self._length:
            self._kept.popleft()

    def _at(self, stamp: float) -> int:
        i = bisect.bisect_right(self._hist_t, stamp) - 1
        return min(max(i, 0), len(self._hist_t) - 1)

    def since(self, stamp: float) -> tuple[float, float]:
        """(path length driven, |heading change|) since ``stamp``.

        A stamp before the history (or in the future) counts from the oldest (newest)
        entry: readings that old are stale and stop the chair anyway.
        """
        if not self._hist_t:
            return 0.0, 0.0
        i = self._at(stamp)
        return self.path - self._hist_s[i], abs(self.pose.theta - self._hist_th[i])

    def pose_at(self, stamp: float) -> Pose:
        """The pose at ``stamp`` (the newest history entry not after it)."""
        if not self._hist_t:
            return self.pose
        i = self._at(stamp)
        return Pose(self._hist_x[i], self._hist_y[i], self._hist_th[i])

    def to_current(self, points: FloatArray, stamp: float) -> FloatArray:
        """``points`` (N, 2) given in the chair frame at ``stamp``, in the current frame."""
        if not self._hist_t:
            return points
        i = self._at(stamp)
        x0, y0, th0 = self._hist_x[i], self._hist_y[i], self._hist_th[i]
        c0, s0 = math.cos(th0), math.sin(th0)
        wx = x0 + c0 * points[:, 0] - s0 * points[:, 1]
        wy = y0 + s0 * points[:, 0] + c0 * points[:, 1]
        p = self.pose
        c, s = math.cos(p.theta), math.sin(p.theta)
        dx, dy = wx - p.x, wy - p.y
        return columns(c * dx + s * dy, -s * dx + c * dy)

    def retrace_poses(self) -> FloatArray:
        """(R, 3) the kept footprint poses in the *current* chair frame."""
        if not self._kept:
            return np.zeros((0, 3))
        if self._kept_array is None:
            self._kept_array = np.array([(x, y, th) for x, y, th, _ in self._kept])
            self._local = None
        p = self.pose
        if self._local is not None and self._local[0] is p:
            return self._local[1]  # asked again at the same pose (steering tries arcs)
        kept = self._kept_array
        dx, dy = kept[:, 0] - p.x, kept[:, 1] - p.y
        c, s = math.cos(p.theta), math.sin(p.theta)
        local = columns(c * dx + s * dy, -s * dx + c * dy, kept[:, 2] - p.theta)
        local.flags.writeable = False
        self._local = (p, local)
        return local

    def clear_retrace(self) -> None:
        """Forget the retrace buffer (e.g. after the chair was moved while off)."""
        self._kept.clear()
        self._kept_array = None
