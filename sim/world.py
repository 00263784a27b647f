"""World files: the course, the chair and its laser, as validated frozen dataclasses.

A world file is YAML (schema version 1)::

    version: 1
    name: shuttle-run
    description: ...
    control_period: 0.05          # s; the policies' tick
    obstacles:                    # walls and obstacles, all static
      - box: {center: [x, y], size: [w, h], angle_deg: 0}
      - polygon: [[x, y], [x, y], [x, y], ...]     # simple polygon, >= 3 vertices
      - segment: [[x, y], [x, y]]                  # a zero-thickness wall
    start: {pose: [x, y, theta_deg]}
    goal: {position: [x, y], radius: 0.5}
    chair:                        # every key optional (defaults: the paper's robot)
      footprint: {circle: {radius: 0.3}} | {rectangle: {length: 0.63, width: 0.5}}
      v_max: 0.6                  # m/s
      omega_max_deg: 45           # deg/s
      accel_max: 0.5              # m/s^2
      alpha_max_deg: 90           # deg/s^2
      wheel_base: 0.4             # m, for the wheel-speed power model and odometry
    laser:                        # every key optional
      range: 4.0                  # m
      fov_deg: 180
      segments: 5
      rays_per_segment: 8
      mount: [0.2, 0.0]           # m, laser origin in the chair frame (x forward)
    noise:                        # every key optional; zero = noise-free
      range_std: 0.0              # m, Gaussian on every ray
      odometry_std: 0.0           # relative, Gaussian on measured v and omega

Unknown keys are refused, and every error names the file and the key path (e.g.
``worlds/x.yaml: obstacles[3].box.size: ...``). Angles are written in degrees in the
file and held in radians. Coordinates are metres in a right-handed frame, theta = 0
along +x, counter-clockwise positive.

Laser geometry: the field of view is split into ``segments`` equal sectors, segment 0 on
the right (clockwise-most), increasing counter-clockwise; each sector holds
``rays_per_segment`` rays at the centres of equal sub-sectors. A ray that hits nothing
within ``range`` reads ``range``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import yaml

from .errors import WorldError

FloatArray = npt.NDArray[np.float64]
Point = tuple[float, float]


@dataclass(frozen=True)
class Pose:
    """Planar pose: position in metres, heading in radians."""

    x: float
    y: float
    theta: float


@dataclass(frozen=True)
class Box:
    """A rectangle, possibly rotated about its centre."""

    center: Point
    size: Point
    angle: float = 0.0
    """Rotation, radians."""

    def vertices(self) -> list[Point]:
        """Corners, counter-clockwise."""
        hw, hh = self.size[0] / 2, self.size[1] / 2
        c, s = math.cos(self.angle), math.sin(self.angle)
        cx, cy = self.center
        local = [(-hw, -hh), (hw, -hh), (hw, hh), (-hw, hh)]
        return [(cx + c * x - s * y, cy + s * x + c * y) for x, y in local]

    @property
    def axis_aligned(self) -> bool:
        """True when the box's edges are parallel to the axes (the kernel's fast path)."""
        return math.isclose(math.remainder(self.angle, math.pi / 2), 0.0, abs_tol=1e-12)

    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the vertices."""
        xs, ys = zip(*self.vertices(), strict=True)
        return min(xs), min(ys), max(xs), max(ys)


@dataclass(frozen=True)
class Polygon:
    """A simple polygon given by its vertices (either orientation)."""

    points: tuple[Point, ...]

    def vertices(self) -> list[Point]:
        """Vertices as given."""
        return list(self.points)


@dataclass(frozen=True)
class Segment:
    """A zero-thickness wall between two points."""

    a: Point
    b: Point

    def vertices(self) -> list[Point]:
        """The two end points."""
        return [self.a, self.b]


Obstacle = Box | Polygon | Segment


def obstacle_edges(obstacle: Obstacle) -> list[tuple[Point, Point]]:
    """The edges of an obstacle as point pairs (a segment is its own single edge)."""
    if isinstance(obstacle, Segment):
        return [(obstacle.a, obstacle.b)]
    v = obstacle.vertices()
    return [(v[i], v[(i + 1) % len(v)]) for i in range(len(v))]


@dataclass(frozen=True)
class Footprint:
    """The chair's outline, centred on the midpoint of the drive axle."""

    kind: Literal["circle", "rectangle"]
    radius: float = 0.0
    """Circle radius, m (circle only)."""
    length: float = 0.0
    """Extent along the heading, m (rectangle only)."""
    width: float = 0.0
    """Extent across the heading, m (rectangle only)."""

    @property
    def bounding_radius(self) -> float:
        """Radius of the smallest circle about the centre that holds the footprint."""
        if self.kind == "circle":
            return self.radius
        return math.hypot(self.length / 2, self.width / 2)


@dataclass(frozen=True)
class ChairModel:
    """Differential-drive chair: footprint and kinematic limits."""

    footprint: Footprint = Footprint("circle", radius=0.3)
    """Outline used for contacts."""
    v_max: float = 0.6
    """Forward speed cap, m/s."""
    omega_max: float = math.pi / 4
    """Turn-rate cap, rad/s."""
    accel_max: float = 0.5
    """Linear acceleration limit, m/s^2."""
    alpha_max: float = math.pi / 2
    """Angular acceleration limit, rad/s^2."""
    wheel_base: float = 0.4
    """Distance between the drive wheels, m."""


@dataclass(frozen=True)
class LaserModel:
    """A planar laser scanner reduced to per-segment minimum ranges."""

    range: float = 4.0
    """Maximum range, m; no return reads this value."""
    fov: float = math.pi
    """Field of view, radians, centred on the heading."""
    segments: int = 5
    """Number of sectors, each reporting its minimum range."""
    rays_per_segment: int = 8
    """Rays cast per sector."""
    mount: Point = (0.2, 0.0)
    """Laser origin in the chair frame, m (x forward, y left)."""

    @property
    def n_rays(self) -> int:
        """Total rays per scan."""
        return self.segments * self.rays_per_segment

    def ray_angles(self) -> FloatArray:
        """Ray directions in the chair frame, radians, segment 0 first (right to left)."""
        n = self.n_rays
        angles: FloatArray = (np.arange(n, dtype=np.float64) + 0.5) * (self.fov / n) - self.fov / 2
        return angles


@dataclass(frozen=True)
class NoiseModel:
    """Sensor noise; all zero means a noise-free (deterministic) simulation."""

    range_std: float = 0.0
    """Standard deviation of Gaussian noise added to every ray, m."""
    odometry_std: float = 0.0
    """Relative standard deviation of the measured v and omega."""


@dataclass(frozen=True)
class World:
    """A validated world file."""

    name: str
    description: str
    control_period: float
    """Seconds per control step."""
    obstacles: tuple[Obstacle, ...]
    start: Pose
    goal: Point
    goal_radius: float
    """Distance from the goal (or start, on the way back) that counts as reached, m."""
    chair: ChairModel
    laser: LaserModel
    noise: NoiseModel
    source: str = ""
    """Path the world was loaded from ('' if built in code)."""
    sha256: str = ""
    """SHA-256 of the file's bytes, hex ('' if built in code)."""

    def edges(self) -> FloatArray:
        """Every obstacle edge as rows (x0, y0, x1, y1)."""
        rows = [(*a, *b) for ob in self.obstacles for a, b in obstacle_edges(ob)]
        return np.array(rows, dtype=np.float64).reshape(-1, 4)

    def aabbs(self) -> FloatArray:
        """Axis-aligned boxes as rows (xmin, ymin, xmax, ymax)."""
        rows = [ob.bounds() for ob in self.obstacles if isinstance(ob, Box) and ob.axis_aligned]
        return np.array(rows, dtype=np.float64).reshape(-1, 4)

    def other_edges(self) -> FloatArray:
        """Edges of every obstacle that is *not* an axis-aligned box, rows (x0, y0, x1, y1)."""
        rows = [
            (*a, *b)
            for ob in self.obstacles
            if not (isinstance(ob, Box) and ob.axis_aligned)
            for a, b in obstacle_edges(ob)
        ]
        return np.array(rows, dtype=np.float64).reshape(-1, 4)


# --------------------------------------------------------------------------- loading

BUILTIN_DIR = "worlds"


def builtin_worlds() -> list[str]:
    """Names of the worlds shipped with the package."""
    root = resources.files(__package__).joinpath(BUILTIN_DIR)
    return sorted(p.name[: -len(".yaml")] for p in root.iterdir() if p.name.endswith(".yaml"))


def resolve_world(name_or_path: str | Path) -> Path:
    """A path as given if it exists, else the shipped world of that name."""
    path = Path(name_or_path)
    if path.exists():
        return path
    candidate = resources.files(__package__).joinpath(BUILTIN_DIR, f"{name_or_path}.yaml")
    if candidate.is_file():
        return Path(str(candidate))
    raise WorldError(
        f"no world file {str(name_or_path)!r}; shipped worlds: {', '.join(builtin_worlds())}"
    )


def load_world(name_or_path: str | Path) -> World:
    """Load and validate a world file (a path, or the name of a shipped world)."""
    path = resolve_world(name_or_path)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise WorldError(f"{path}: cannot read world file: {err}") from err
    try:
        doc = yaml.safe_load(raw)
    except yaml.YAMLError as err:
        raise WorldError(f"{path}: not valid YAML: {err}") from err
    world = parse_world(doc, str(path))
    return _replace_source(world, str(path), hashlib.sha256(raw).hexdigest())


def _replace_source(world: World, source: str, sha: str) -> World:
    return dataclasses.replace(world, source=source, sha256=sha)


class _Reader:
    """Walks a parsed YAML document, naming the file and key path in every error."""

    def __init__(self, where: str) -> None:
        self.where = where

    def fail(self, key: str, msg: str) -> WorldError:
        return WorldError(f"{self.where}: {key}: {msg}")

    def mapping(
        self,
        value: Any,
        key: str,
        allowed: set[str],
        required: frozenset[str] | set[str] = frozenset(),
    ) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise self.fail(key, f"expected a mapping, got {type(value).__name__}")
        unknown = sorted(set(value) - allowed)
        if unknown:
            raise self.fail(key, f"unknown key(s) {unknown}; allowed: {sorted(allowed)}")
        missing = sorted(required - set(value))
        if missing:
            raise self.fail(key, f"missing required key(s) {missing}")
        return value

    def number(
        self, value: Any, key: str, *, positive: bool = False, nonneg: bool = False
    ) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(key, f"expected a number, got {value!r}")
        x = float(value)
        if not math.isfinite(x):
            raise self.fail(key, f"must be finite, got {value!r}")
        if positive and x <= 0:
            raise self.fail(key, f"must be > 0, got {value!r}")
        if nonneg and x < 0:
            raise self.fail(key, f"must be >= 0, got {value!r}")
        return x

    def integer(self, value: Any, key: str, minimum: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"expected an integer, got {value!r}")
        if value < minimum:
            raise self.fail(key, f"must be >= {minimum}, got {value}")
        return value

    def point(self, value: Any, key: str) -> Point:
        if not isinstance(value, list | tuple) or len(value) != 2:
            raise self.fail(key, f"expected [x, y], got {value!r}")
        return (self.number(value[0], f"{key}[0]"), self.number(value[1], f"{key}[1]"))

    def string(self, value: Any, key: str) -> str:
        if not isinstance(value, str):
            raise self.fail(key, f"expected a string, got {value!r}")
        return value


def parse_world(doc: Any, where: str = "<world>") -> World:
    """Validate a parsed world document (see the module docstring for the schema)."""
    r = _Reader(where)
    top = r.mapping(
        doc,
        "(top level)",
        {
            "version",
            "name",
            "description",
            "control_period",
            "obstacles",
            "start",
            "goal",
            "chair",
            "laser",
            "noise",
        },
        {"version", "name", "control_period", "obstacles", "start", "goal"},
    )
    if top["version"] != 1:
        raise r.fail(
            "version", f"unsupported world file version {top['version']!r} (this build reads 1)"
        )
    obstacles_raw = top["obstacles"]
    if not isinstance(obstacles_raw, list) or not obstacles_raw:
        raise r.fail("obstacles", "expected a non-empty list")
    obstacles = tuple(_obstacle(r, item, f"obstacles[{i}]") for i, item in enumerate(obstacles_raw))
    start_m = r.mapping(top["start"], "start", {"pose"}, {"pose"})
    pose = start_m["pose"]
    if not isinstance(pose, list) or len(pose) != 3:
        raise r.fail("start.pose", f"expected [x, y, theta_deg], got {pose!r}")
    start = Pose(
        r.number(pose[0], "start.pose[0]"),
        r.number(pose[1], "start.pose[1]"),
        math.radians(r.number(pose[2], "start.pose[2]")),
    )
    goal_m = r.mapping(top["goal"], "goal", {"position", "radius"}, {"position"})
    goal = r.point(goal_m["position"], "goal.position")
    goal_radius = r.number(goal_m.get("radius", 0.5), "goal.radius", positive=True)
    world = World(
        name=r.string(top["name"], "name"),
        description=r.string(top.get("description", ""), "description"),
        control_period=r.number(top["control_period"], "control_period", positive=True),
        obstacles=obstacles,
        start=start,
        goal=goal,
        goal_radius=goal_radius,
        chair=_chair(r, top.get("chair", {})),
        laser=_laser(r, top.get("laser", {})),
        noise=_noise(r, top.get("noise", {})),
    )
    if world.control_period > 1.0:
        raise r.fail(
            "control_period", f"{world.control_period} s is too slow for a chair (max 1 s)"
        )
    _check_placement(r, world)
    return world


def _obstacle(r: _Reader, item: Any, key: str) -> Obstacle:
    m = r.mapping(item, key, {"box", "polygon", "segment"})
    if len(m) != 1:
        raise r.fail(key, "each obstacle has exactly one of box, polygon, segment")
    kind, body = next(iter(m.items()))
    if kind == "box":
        b = r.mapping(body, f"{key}.box", {"center", "size", "angle_deg"}, {"center", "size"})
        size = r.point(b["size"], f"{key}.box.size")
        if size[0] <= 0 or size[1] <= 0:
            raise r.fail(f"{key}.box.size", f"width and height must be > 0, got {list(size)}")
        return Box(
            r.point(b["center"], f"{key}.box.center"),
            size,
            math.radians(r.number(b.get("angle_deg", 0.0), f"{key}.box.angle_deg")),
        )
    if kind == "polygon":
        if not isinstance(body, list) or len(body) < 3:
            raise r.fail(f"{key}.polygon", "expected a list of at least 3 [x, y] vertices")
        pts = tuple(r.point(p, f"{key}.polygon[{j}]") for j, p in enumerate(body))
        crossing = _self_intersection(pts)
        if crossing is not None:
            raise r.fail(
                f"{key}.polygon",
                f"edges {crossing[0]} and {crossing[1]} cross: a polygon must be simple",
            )
        if _polygon_area(pts) < 1e-9:
            raise r.fail(f"{key}.polygon", "polygon has zero area")
        return Polygon(pts)
    if not isinstance(body, list) or len(body) != 2:
        raise r.fail(f"{key}.segment", "expected [[x0, y0], [x1, y1]]")
    a, b2 = r.point(body[0], f"{key}.segment[0]"), r.point(body[1], f"{key}.segment[1]")
    if a == b2:
        raise r.fail(f"{key}.segment", "segment has zero length")
    return Segment(a, b2)


def _polygon_area(pts: tuple[Point, ...]) -> float:
    s = sum(
        pts[i][0] * pts[(i + 1) % len(pts)][1] - pts[(i + 1) % len(pts)][0] * pts[i][1]
        for i in range(len(pts))
    )
    return abs(s) / 2


def _self_intersection(pts: tuple[Point, ...]) -> tuple[int, int] | None:
    """The first pair of non-adjacent edges that touch or cross, or None (edge i: i -> i+1)."""
    n = len(pts)
    edges = [(pts[i], pts[(i + 1) % n]) for i in range(n)]
    for i in range(n):
        for j in range(i + 1, n):
            if j == i + 1 or (i == 0 and j == n - 1):
                continue
            if _segments_touch(*edges[i], *edges[j]):
                return i, j
    return None


def _segments_touch(p: Point, q: Point, a: Point, b: Point) -> bool:
    def orient(u: Point, v: Point, w: Point) -> float:
        return (v[0] - u[0]) * (w[1] - u[1]) - (v[1] - u[1]) * (w[0] - u[0])

    def on(u: Point, v: Point, w: Point) -> bool:
        return min(u[0], v[0]) <= w[0] <= max(u[0], v[0]) and min(u[1], v[1]) <= w[1] <= max(
            u[1], v[1]
        )

    d1, d2, d3, d4 = orient(a, b, p), orient(a, b, q), orient(p, q, a), orient(p, q, b)
    if ((d1 > 0) != (d2 > 0)) and ((d3 > 0) != (d4 > 0)) and 0 not in (d1, d2, d3, d4):
        return True
    return (
        (d1 == 0 and on(a, b, p))
        or (d2 == 0 and on(a, b, q))
        or (d3 == 0 and on(p, q, a))
        or (d4 == 0 and on(p, q, b))
    )


def _chair(r: _Reader, raw: Any) -> ChairModel:
    m = r.mapping(
        raw,
        "chair",
        {"footprint", "v_max", "omega_max_deg", "accel_max", "alpha_max_deg", "wheel_base"},
    )
    d = ChairModel()
    footprint = d.footprint
    if "footprint" in m:
        f = r.mapping(m["footprint"], "chair.footprint", {"circle", "rectangle"})
        if len(f) != 1:
            raise r.fail("chair.footprint", "give exactly one of circle, rectangle")
        if "circle" in f:
            c = r.mapping(f["circle"], "chair.footprint.circle", {"radius"}, {"radius"})
            footprint = Footprint(
                "circle",
                radius=r.number(c["radius"], "chair.footprint.circle.radius", positive=True),
            )
        else:
            c = r.mapping(
                f["rectangle"],
                "chair.footprint.rectangle",
                {"length", "width"},
                {"length", "width"},
            )
            footprint = Footprint(
                "rectangle",
                length=r.number(c["length"], "chair.footprint.rectangle.length", positive=True),
                width=r.number(c["width"], "chair.footprint.rectangle.width", positive=True),
            )
    return ChairModel(
        footprint=footprint,
        v_max=r.number(m.get("v_max", d.v_max), "chair.v_max", positive=True),
        omega_max=math.radians(
            r.number(
                m.get("omega_max_deg", math.degrees(d.omega_max)),
                "chair.omega_max_deg",
                positive=True,
            )
        ),
        accel_max=r.number(m.get("accel_max", d.accel_max), "chair.accel_max", positive=True),
        alpha_max=math.radians(
            r.number(
                m.get("alpha_max_deg", math.degrees(d.alpha_max)),
                "chair.alpha_max_deg",
                positive=True,
            )
        ),
        wheel_base=r.number(m.get("wheel_base", d.wheel_base), "chair.wheel_base", positive=True),
    )


def _laser(r: _Reader, raw: Any) -> LaserModel:
    m = r.mapping(raw, "laser", {"range", "fov_deg", "segments", "rays_per_segment", "mount"})
    d = LaserModel()
    fov = math.radians(
        r.number(m.get("fov_deg", math.degrees(d.fov)), "laser.fov_deg", positive=True)
    )
    if fov > 2 * math.pi + 1e-9:
        raise r.fail("laser.fov_deg", "field of view cannot exceed 360 degrees")
    return LaserModel(
        range=r.number(m.get("range", d.range), "laser.range", positive=True),
        fov=fov,
        segments=r.integer(m.get("segments", d.segments), "laser.segments", 1),
        rays_per_segment=r.integer(
            m.get("rays_per_segment", d.rays_per_segment), "laser.rays_per_segment", 1
        ),
        mount=r.point(m.get("mount", list(d.mount)), "laser.mount"),
    )


def _noise(r: _Reader, raw: Any) -> NoiseModel:
    m = r.mapping(raw, "noise", {"range_std", "odometry_std"})
    return NoiseModel(
        range_std=r.number(m.get("range_std", 0.0), "noise.range_std", nonneg=True),
        odometry_std=r.number(m.get("odometry_std", 0.0), "noise.odometry_std", nonneg=True),
    )


def _check_placement(r: _Reader, world: World) -> None:
    """The chair must start clear of every obstacle, and the goal must not be inside one."""
    edges = world.edges()
    clearance = world.chair.footprint.bounding_radius
    sx, sy = world.start.x, world.start.y
    if _min_distance(edges, sx, sy) < clearance or _inside_any(world, sx, sy):
        raise r.fail(
            "start.pose", f"the chair (radius {clearance:.3f} m) overlaps an obstacle at the start"
        )
    gx, gy = world.goal
    if _min_distance(edges, gx, gy) < clearance or _inside_any(world, gx, gy):
        raise r.fail(
            "goal.position", f"the chair (radius {clearance:.3f} m) cannot stand at the goal"
        )
    if math.hypot(gx - sx, gy - sy) <= 2 * world.goal_radius:
        raise r.fail("goal.position", "goal and start are closer than twice the goal radius")


def _min_distance(edges: FloatArray, px: float, py: float) -> float:
    a, b = edges[:, :2], edges[:, 2:]
    ab = b - a
    t = np.clip(
        ((px - a[:, 0]) * ab[:, 0] + (py - a[:, 1]) * ab[:, 1])
        / np.maximum((ab**2).sum(1), 1e-300),
        0,
        1,
    )
    closest = a + t[:, None] * ab
    return float(np.min(np.hypot(closest[:, 0] - px, closest[:, 1] - py)))


def _inside_any(world: World, px: float, py: float) -> bool:
    """True when the point lies inside a box or polygon (even-odd rule)."""
    for ob in world.obstacles:
        if isinstance(ob, Segment):
            continue
        v = ob.vertices()
        inside = False
        for (x0, y0), (x1, y1) in zip(v, v[1:] + v[:1], strict=True):
            if (y0 > py) != (y1 > py) and px < x0 + (py - y0) * (x1 - x0) / (y1 - y0):
                inside = not inside
        if inside:
            return True
    return False
