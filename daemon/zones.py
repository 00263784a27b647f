"""Geometry of the proximity zones: obstacle points from range segments, swept paths.

Everything is in the chair frame at the current instant: origin at the midpoint of the
drive axle, x forward, y left (the frame of :class:`~paretochair.daemon.config.Footprint`
and of the laser mount).

**Obstacle points.** A segment reports the minimum range over its window of bearings,
but not *where* in the window the nearest return lies, so every bearing of the window
is assumed (sampled at least every ``bearing_step``, edges included): the worst case.
A reading is aged before use: the distance driven since its stamp (plus a share for
odometry error) is taken off the range, and the window is widened by the heading change
since then. An invalid or missing segment is an obstacle at 0 m — touching the footprint
along every bearing of its window — never "nothing in range". A valid reading at the
laser's full range is free.

**Swept path.** A command (v, ω) is followed along its arc: poses every ``step`` metres
of travel of the footprint's fastest point (|v| + |ω|·r, r the bounding radius), exact
unicycle integration. An obstacle point *collides* at a pose when it lies inside the
inflated footprint deeper than it did at the start (plus a small tolerance): a point
the chair already touches stops motion that would press into it, not motion away from
it. The tolerance never reaches past ``limit`` (the envelope passes the inflation less
the tolerance): each tick starts from the depth reached, so tolerating a few mm of
pressing per tick would otherwise ratchet a point through the inflation into the
footprint itself, tick by tick. The *free distance* is the travel before the first
collision.

**Stopping.** Under a command scaled by s ∈ [0, 1] along the same arc, the fastest point
travels at most ``s·w·T + s²·(v²/(2a) + ω²·r/(2α))`` before standstill, with ``T`` the
reaction time and (a, α) the deceleration (:func:`stopping_scale` solves for the largest
s that stops within the free distance).

**Tail.** The laser sees only the front half-plane from its mount. Points of the outline
behind the axle must stay inside the current footprint or the retrace buffer (the area
swept recently, :mod:`paretochair.daemon.retrace`) along the path: otherwise the motion is
*blind* (reversing into unseen space, or the tail swinging out when a long chair turns).
A round chair turning on the spot moves no part of its outline anywhere new, so that is
not blind.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from .config import Footprint, LaserSettings

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.intp]

#: Depth (m) by which a point must press further into the footprint to count as a collision.
PRESS_TOLERANCE = 0.005
#: Added to the bounding radius when deciding which points a sweep looks at, m (for the
#: rounding of the computed poses; a collision is at least ``PRESS_TOLERANCE`` deep).
REACH_SLACK = 1e-6
#: Outline samples per metre of perimeter (at least 16 in all).
OUTLINE_DENSITY = 40.0


@dataclass(frozen=True)
class Shape:
    """A footprint as the zone geometry uses it (optionally inflated)."""

    kind: str
    """``circle`` or ``rectangle``."""
    radius: float
    """Circle radius, m (0 for a rectangle)."""
    half_length: float
    """Rectangle half extent along x, m (0 for a circle)."""
    half_width: float
    """Rectangle half extent along y, m (0 for a circle)."""

    @classmethod
    def of(cls, footprint: Footprint, inflation: float = 0.0) -> Shape:
        """The shape of ``footprint`` grown by ``inflation`` on every side."""
        if footprint.circle is not None:
            return cls("circle", footprint.circle.radius + inflation, 0.0, 0.0)
        rect = footprint.rectangle
        if rect is None:  # pragma: no cover - the config validator excludes it
            raise ValueError("footprint has no shape")
        return cls("rectangle", 0.0, rect.length / 2 + inflation, rect.width / 2 + inflation)

    @property
    def bounding_radius(self) -> float:
        """Radius of the smallest circle about the origin that holds the shape."""
        if self.kind == "circle":
            return self.radius
        return math.hypot(self.half_length, self.half_width)

    def depth(self, x: FloatArray, y: FloatArray) -> FloatArray:
        """How far each point lies inside the shape (negative: outside), m."""
        if self.kind == "circle":
            out: FloatArray = self.radius - np.hypot(x, y)
            return out
        inside: FloatArray = np.minimum(self.half_length - np.abs(x), self.half_width - np.abs(y))
        return inside

    def outline(self) -> FloatArray:
        """(N, 2) points on the outline, evenly spaced."""
        if self.kind == "circle":
            n = max(16, math.ceil(2 * math.pi * self.radius * OUTLINE_DENSITY))
            angles = np.arange(n) * (2 * math.pi / n)
            return np.column_stack((self.radius * np.cos(angles), self.radius * np.sin(angles)))
        a, b = self.half_length, self.half_width
        corners = np.array([(a, b), (-a, b), (-a, -b), (a, -b), (a, b)])
        pts = []
        for p, q in itertools.pairwise(corners):
            n = max(4, math.ceil(float(np.hypot(*(q - p))) * OUTLINE_DENSITY))
            t = np.arange(n)[:, None] / n
            pts.append(p + t * (q - p))
        return np.vstack(pts)

    def exit_distance(self, origin: tuple[float, float], bearings: FloatArray) -> FloatArray:
        """Distance from ``origin`` (inside the shape) along each bearing to the outline."""
        ox, oy = origin
        c, s = np.cos(bearings), np.sin(bearings)
        if self.kind == "circle":
            # |o + t u| = r  ->  t = -(o.u) + sqrt((o.u)^2 - |o|^2 + r^2)
            ou = ox * c + oy * s
            disc = ou * ou - (ox * ox + oy * oy) + self.radius**2
            out: FloatArray = -ou + np.sqrt(np.maximum(disc, 0.0))
            return out
        with np.errstate(divide="ignore"):
            tx = np.where(c > 0, (self.half_length - ox) / c, (-self.half_length - ox) / c)
            ty = np.where(s > 0, (self.half_width - oy) / s, (-self.half_width - oy) / s)
        tx = np.where(np.abs(c) < 1e-12, np.inf, tx)
        ty = np.where(np.abs(s) < 1e-12, np.inf, ty)
        exit_: FloatArray = np.maximum(np.minimum(tx, ty), 0.0)
        return exit_


@dataclass(frozen=True)
class SegmentWindow:
    """The bearings one range segment covers, seen from the laser mount."""

    index: int
    """Segment index (0 = rightmost)."""
    low: float
    """Clockwise-most bearing, rad."""
    high: float
    """Counter-clockwise-most bearing, rad."""


def segment_windows(laser: LaserSettings) -> tuple[SegmentWindow, ...]:
    """The windows of every segment, segment 0 on the right (DBC order)."""
    width = laser.fov / laser.segments
    start = -laser.fov / 2
    return tuple(
        SegmentWindow(i, start + i * width, start + (i + 1) * width) for i in range(laser.segments)
    )


@dataclass(frozen=True)
class AgedReading:
    """A segment's reading made ready for the zone check."""

    index: int
    """Segment index."""
    distance: float
    """Range after ageing, m; 0 means touching (invalid, missing, or aged to nothing)."""
    widen: float
    """Extra bearing on each side of the window, rad (heading change since the stamp)."""
    free: bool
    """A valid reading at full range: nothing in the window within range."""


class ObstacleGeometry:
    """Turns aged readings into obstacle points (precomputed per segment window).

    Args:
        windows: Every segment's window.
        mount: Laser origin in the chair frame, m.
        shape: The (inflated) footprint, for "touching" distances.
        bearing_step: Largest gap between sampled bearings, rad.
    """

    def __init__(
        self,
        windows: tuple[SegmentWindow, ...],
        mount: tuple[float, float],
        shape: Shape,
        bearing_step: float,
    ) -> None:
        self._mount = np.array(mount, dtype=np.float64)
        self._shape = shape
        self._bearings: list[FloatArray] = []
        self._units: list[FloatArray] = []
        self._touch: list[FloatArray] = []
        self._windows = windows
        for w in windows:
            n = max(2, math.ceil((w.high - w.low) / bearing_step) + 1)
            bearings = np.linspace(w.low, w.high, n)
            self._bearings.append(bearings)
            self._units.append(np.column_stack((np.cos(bearings), np.sin(bearings))))
            self._touch.append(shape.exit_distance(mount, bearings))

    def arc(self, index: int, distance: float) -> FloatArray:
        """(n, 2) the window of segment ``index`` sampled at ``distance`` from the mount."""
        pts: FloatArray = self._mount + distance * self._units[index]
        return pts

    def points(self, readings: tuple[AgedReading, ...]) -> tuple[FloatArray, FloatArray]:
        """Obstacle points for every reading, and the segment index of each point.

        Returns:
            ``(points, segment)``: (M, 2) points in the chair frame, (M,) segment indices.
        """
        chosen = [r for r in readings if not r.free]
        if not chosen:
            return np.zeros((0, 2)), np.zeros(0)
        # the extra bearings of every widened window at once (the heading turned since
        # the reading): its two edges moved out by the turn
        widened = [r for r in chosen if r.widen > 1e-9]
        extra_units: FloatArray = np.zeros((0, 2))
        extra_touch: FloatArray = np.zeros(0)
        if widened:
            edges = np.array(
                [
                    (self._windows[r.index].low - r.widen, self._windows[r.index].high + r.widen)
                    for r in widened
                ]
            ).ravel()
            extra_units = columns(np.cos(edges), np.sin(edges))
            extra_touch = self._shape.exit_distance((self._mount[0], self._mount[1]), edges)
        # every reading's bearings (its window, then its two widened edges) in one array,
        # so that the points are a few whole-array operations, not a few per reading
        units: list[FloatArray] = []
        touch: list[FloatArray] = []
        counts: list[int] = []
        k = 0
        for reading in chosen:
            i = reading.index
            units.append(self._units[i])
            touch.append(self._touch[i])
            n = len(self._touch[i])
            if reading.widen > 1e-9:
                units.append(extra_units[2 * k : 2 * k + 2])
                touch.append(extra_touch[2 * k : 2 * k + 2])
                n += 2
                k += 1
            counts.append(n)
        distance = np.array([r.distance for r in chosen]).repeat(counts)
        # never closer than the outline: "at 0 m" means touching, not inside the chair
        reach = np.maximum(distance, np.concatenate(touch))
        points: FloatArray = self._mount + reach[:, None] * np.concatenate(units)
        owners = np.array([float(r.index) for r in chosen]).repeat(counts)
        return points, owners


def columns(*cols: npt.NDArray[np.floating[Any]]) -> FloatArray:
    """The 1-D arrays ``cols`` (of one length) as the columns of one new (n, k) array.

    What ``np.column_stack`` gives for 1-D arrays, without its generality: this is called
    several times a tick.
    """
    out = np.empty((len(cols[0]), len(cols)))
    for j, col in enumerate(cols):
        out[:, j] = col
    return out


def point_speed(v: float, omega: float, radius: float) -> float:
    """Speed of the fastest point of a footprint of bounding ``radius`` under (v, ω)."""
    return abs(v) + abs(omega) * radius


def path_poses(v: float, omega: float, radius: float, step: float, length: float) -> FloatArray:
    """(K, 3) poses (x, y, θ) along the arc of (v, ω), every ``step`` of fastest-point travel.

    Pose 0 is the start (0, 0, 0); the last is at ``length`` or just beyond. A command
    with no motion gives the start pose alone.
    """
    w = point_speed(v, omega, radius)
    if w <= 1e-9:
        return np.zeros((1, 3))
    k = math.ceil(length / step)
    t = np.arange(k + 1) * (step / w)
    theta = omega * t
    if abs(omega) < 1e-9:
        x, y = v * t, np.zeros_like(t)
    else:
        rho = v / omega
        x, y = rho * np.sin(theta), rho * (1.0 - np.cos(theta))
    return columns(x, y, theta)


class Paths:
    """:func:`path_poses` of one footprint at one step, remembered for the commands asked
    for lately: a tick asks for the arc of one command several times, over several
    lengths (the blind check, the zones, the driven check; the steering's tries).

    Every arc is computed to at least ``least`` metres and a shorter one is its prefix,
    which is exactly what :func:`path_poses` would compute for it (pose k is at k steps
    whatever the length). The arrays are read-only.

    Args:
        radius: The footprint's bounding radius, m.
        step: Travel of the fastest point between poses, m.
        least: Length every arc is computed to at least, m.
        size: Commands remembered.
    """

    def __init__(self, radius: float, step: float, least: float, size: int = 16) -> None:
        self._radius = radius
        self._step = step
        self._least = least
        self._size = size
        self._arcs: dict[tuple[float, float], FloatArray] = {}

    def __len__(self) -> int:
        """Commands remembered now."""
        return len(self._arcs)

    def poses(self, v: float, omega: float, length: float) -> FloatArray:
        """``path_poses(v, omega, radius, step, length)``."""
        key = (v, omega)
        arc = self._arcs.get(key)
        k = math.ceil(length / self._step)
        if arc is None or (len(arc) > 1 and len(arc) < k + 1):
            arc = path_poses(v, omega, self._radius, self._step, max(length, self._least))
            arc.flags.writeable = False
            if len(self._arcs) >= self._size:
                self._arcs.clear()
            self._arcs[key] = arc
        return arc if len(arc) == 1 else arc[: k + 1]


def _in_pose_frames(points: FloatArray, poses: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Coordinates of ``points`` (M, 2) in each pose's frame: two (K, M) arrays."""
    dx = points[None, :, 0] - poses[:, 0:1]
    dy = points[None, :, 1] - poses[:, 1:2]
    c, s = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
    return c * dx + s * dy, -s * dx + c * dy


@dataclass(frozen=True)
class Sweep:
    """Result of sweeping the footprint along a path."""

    free: float
    """Travel of the fastest point before the first collision, m (``inf``: none within
    the checked length)."""
    segment: int | None
    """Segment whose obstacle point collides first (None: no collision)."""
    range: float
    """That segment's (aged) range, m (``inf`` without a collision)."""


def sweep(
    poses: FloatArray,
    points: FloatArray,
    owners: FloatArray,
    shape: Shape,
    step: float,
    limit: float = math.inf,
) -> Sweep:
    """Free distance along ``poses`` against obstacle ``points`` (see the module doc).

    A point collides where it lies deeper than at the start plus ``PRESS_TOLERANCE``,
    or deeper than ``limit`` (or than at the start, if deeper already): the tolerance
    does not accumulate over ticks.

    Only the points that can lie inside the shape at some pose are looked at closely
    (:func:`_within_reach`), and only at the poses whose centre is within the shape's
    bounding radius of them: a collision means pressing at least ``PRESS_TOLERANCE`` into
    the shape, which no point farther than the bounding radius from the pose's centre can
    do. The depths of the remaining (pose, point) pairs are computed exactly as over the
    whole grid, so the result is the same, bit for bit, at a fraction of the work.
    """
    if len(points) == 0 or len(poses) < 2:
        return Sweep(math.inf, None, math.inf)
    bound = shape.bounding_radius + REACH_SLACK
    idx = _within_reach(poses, points, bound, step)
    if len(idx) == 0:
        return Sweep(math.inf, None, math.inf)
    near = points[idx]
    dx = near[None, :, 0] - poses[1:, 0:1]
    dy = near[None, :, 1] - poses[1:, 1:2]
    rows, cols = (dx * dx + dy * dy <= bound * bound).nonzero()
    if len(rows) == 0:
        return Sweep(math.inf, None, math.inf)
    # the start pose is (0, 0, 0) (pose 0 of path_poses): its frame is the chair's, the
    # points are in it as they are
    start = np.maximum(shape.depth(near[:, 0], near[:, 1]), 0.0)
    allowed = np.maximum(np.minimum(start + PRESS_TOLERANCE, limit), start)
    c, s = np.cos(poses[1:, 2]), np.sin(poses[1:, 2])
    px, py = dx[rows, cols], dy[rows, cols]
    cr, sr = c[rows], s[rows]
    depth = shape.depth(cr * px + sr * py, -sr * px + cr * py)
    (hits,) = (depth > allowed[cols]).nonzero()
    if len(hits) == 0:
        return Sweep(math.inf, None, math.inf)
    first = hits[0]  # (row, col) pairs come in row-major order: the first pose, then column
    k = int(rows[first])  # poses[k + 1] is the first colliding pose
    col = int(idx[cols[first]])
    mount_dist = float(np.hypot(points[col, 0], points[col, 1]))
    return Sweep(k * step, int(owners[col]), mount_dist)


def _within_reach(poses: FloatArray, points: FloatArray, bound: float, step: float) -> IntArray:
    """Indices (ascending) of the points that may come within ``bound`` of a pose's centre.

    The centre travels at most the fastest point's travel, ``step`` per pose, so nothing
    farther than ``bound`` plus the path's length from the start matters. The centres lie
    on one arc (or line): a point farther from it than ``bound`` plus the largest
    deviation of a computed centre from it never comes near (triangle inequality).
    """
    x, y = points[:, 0], points[:, 1]
    reach = bound + (len(poses) - 1) * step
    cx, cy = poses[:, 0], poses[:, 1]
    end_x, end_y = float(cx[-1]), float(cy[-1])
    if abs(end_y) < 1e-9:  # (nearly) straight along x
        dev = float(np.abs(cy).max())
        off = np.abs(y)
        slack = bound + dev + 1e-9
    else:
        # the arc's centre (0, rho) through the start and the end: x² + (y - rho)² = rho²
        rho = (end_x * end_x + end_y * end_y) / (2.0 * end_y)
        dev = float(np.abs(np.hypot(cx, cy - rho) - abs(rho)).max())
        off = np.abs(np.hypot(x, y - rho) - abs(rho))
        slack = bound + dev + 1e-9 * (1.0 + abs(rho))
    keep = (x * x + y * y <= reach * reach) & (off <= slack)
    found: IntArray = keep.nonzero()[0]
    return found


def stopping_scale(
    v: float,
    omega: float,
    radius: float,
    free: float,
    margin: float,
    reaction: float,
    decel: float,
    alpha_decel: float,
) -> float:
    """Largest s in [0, 1] such that (s·v, s·ω) stops within ``free - margin``.

    Travel of the fastest point until standstill: ``s·w·T + s²·A`` with
    ``A = v²/(2·decel) + ω²·r/(2·alpha_decel)`` (linear ramps of both velocities).
    """
    room = free - margin
    if room <= 0.0:
        return 0.0
    if math.isinf(room):
        return 1.0
    w = point_speed(v, omega, radius)
    quad = v * v / (2 * decel) + omega * omega * radius / (2 * alpha_decel)
    lin = w * reaction
    if quad + lin <= room:
        return 1.0
    if quad <= 1e-15:
        return min(1.0, room / lin) if lin > 0 else 1.0
    s = (-lin + math.sqrt(lin * lin + 4 * quad * room)) / (2 * quad)
    return max(0.0, min(1.0, s))


def stopping_travel(
    v: float, omega: float, radius: float, reaction: float, decel: float, alpha_decel: float
) -> float:
    """Travel of the fastest point from (v, ω) until standstill (see :func:`stopping_scale`)."""
    w = point_speed(v, omega, radius)
    return w * reaction + v * v / (2 * decel) + omega * omega * radius / (2 * alpha_decel)


def tail_points(shape: Shape) -> FloatArray:
    """Outline points behind the drive axle (x < 0): the part the laser cannot see."""
    outline = shape.outline()
    tail: FloatArray = outline[outline[:, 0] < -1e-9]
    return tail


@dataclass(frozen=True)
class View:
    """What the laser sees now: bearings within ``half_fov`` of the heading from ``mount``."""

    mount: tuple[float, float]
    """Laser origin in the chair frame, m."""
    half_fov: float
    """Half the field of view, rad."""
    range: float
    """Maximum range, m."""

    def sees(self, x: FloatArray, y: FloatArray) -> BoolArray:
        """True for points within the field of view and range (occlusion not considered:
        obstacles there are the zone check's)."""
        dx, dy = x - self.mount[0], y - self.mount[1]
        seen: BoolArray = (np.abs(np.arctan2(dy, dx)) <= self.half_fov) & (
            np.hypot(dx, dy) <= self.range
        )
        return seen


def blind_motion(
    poses: FloatArray,
    tail: FloatArray,
    shape: Shape,
    retrace: FloatArray,
    tolerance: float,
    view: View,
) -> bool:
    """True when some tail point goes where nothing vouches for the space.

    The rule is about what lies *behind* the axle line, where neither the laser nor the
    chair's own front has been: a tail point along the path is vouched for when it stays
    inside the current footprint, ahead of the current axle line (the laser's half-plane;
    the strip beside the chair between the axle and the laser is a blind spot of the
    sensor layout that no rule on the tail can cover — README, hazards), or inside the
    retrace buffer (each within ``tolerance``).

    Args:
        poses: (K, 3) the path (pose 0 is now).
        tail: (N, 2) tail outline points.
        shape: The (uninflated) footprint.
        retrace: (R, 3) footprint poses of the retrace buffer in the current frame.
        tolerance: A point this far outside still counts as inside, m.
        view: The laser's view.
    """
    if len(poses) < 2 or len(tail) == 0:
        return False
    c, s = np.cos(poses[1:, 2:3]), np.sin(poses[1:, 2:3])
    wx = (poses[1:, 0:1] + c * tail[None, :, 0] - s * tail[None, :, 1]).ravel()
    wy = (poses[1:, 1:2] + s * tail[None, :, 0] + c * tail[None, :, 1]).ravel()
    # the view (an arctan2 per point) only for the points outside and behind the axle
    behind = (shape.depth(wx, wy) < -tolerance) & (wx < -tolerance)
    if not behind.any():
        return False
    wx, wy = wx[behind], wy[behind]
    outside = ~view.sees(wx, wy)
    if not outside.any():
        return False
    if len(retrace) == 0:
        return True
    pts = columns(wx[outside], wy[outside])
    x, y = _in_pose_frames(pts, retrace)
    covered = (shape.depth(x, y) >= -tolerance).any(axis=0)
    return not bool(covered.all())
