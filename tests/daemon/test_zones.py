"""Zone geometry: footprints, worst-case bearings, swept paths, stopping, blind motion."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from paretochair.daemon.config import (
    CircleFootprint,
    Footprint,
    LaserSettings,
    RectangleFootprint,
)
from paretochair.daemon.zones import (
    AgedReading,
    ObstacleGeometry,
    Paths,
    Shape,
    View,
    blind_motion,
    path_poses,
    segment_windows,
    stopping_scale,
    stopping_travel,
    sweep,
    tail_points,
)

CIRCLE = Footprint(circle=CircleFootprint(radius=0.3))
RECT = Footprint(rectangle=RectangleFootprint(length=0.9, width=0.6))
LASER = LaserSettings()  # 180 deg, 5 segments, mount (0.2, 0)


def geometry(shape: Shape) -> ObstacleGeometry:
    return ObstacleGeometry(segment_windows(LASER), LASER.mount, shape, math.radians(2.0))


def free_ahead(reading: AgedReading, shape: Shape, v: float = 0.5, w: float = 0.0) -> float:
    pts, owners = geometry(shape).points((reading,))
    poses = path_poses(v, w, shape.bounding_radius, 0.01, 3.0)
    return sweep(poses, pts, owners, shape, 0.01).free


def test_segment_windows_cover_the_field_of_view_right_to_left():
    windows = segment_windows(LASER)
    assert windows[0].low == pytest.approx(-math.pi / 2)
    assert windows[-1].high == pytest.approx(math.pi / 2)
    for a, b in itertools.pairwise(windows):
        assert a.high == pytest.approx(b.low)


def test_depth_is_positive_inside_and_negative_outside():
    c = Shape.of(CIRCLE)
    r = Shape.of(RECT)
    depth = c.depth(np.array([0.0, 0.31]), np.array([0.0, 0.0]))
    assert depth[0] == pytest.approx(0.3)
    assert depth[1] < 0
    assert r.depth(np.array([0.44]), np.array([0.29]))[0] == pytest.approx(0.01)
    assert r.depth(np.array([0.46]), np.array([0.0]))[0] < 0


def test_the_outline_lies_on_the_footprint():
    for fp in (CIRCLE, RECT):
        shape = Shape.of(fp)
        pts = shape.outline()
        assert np.allclose(shape.depth(pts[:, 0], pts[:, 1]), 0.0, atol=1e-12)
        tail = tail_points(shape)
        assert len(tail) > 0
        assert np.all(tail[:, 0] < 0)


@pytest.mark.safety("SR-ZONE-02")
def test_a_reading_beside_the_straight_ahead_segment_counts_as_in_the_path_below_097_m():
    # segment 3 spans 18..54 degrees; its minimum may lie at 18 degrees: y = d sin 18
    shape = Shape.of(CIRCLE)
    assert math.isfinite(free_ahead(AgedReading(3, 0.95, 0.0, False), shape))
    assert free_ahead(AgedReading(3, 1.00, 0.0, False), shape) == math.inf


@pytest.mark.safety("SR-ZONE-02")
def test_a_post_at_18_degrees_and_058_m_is_in_the_path_although_the_segment_centre_misses_it():
    shape = Shape.of(CIRCLE)
    centre = math.radians(36.0)
    post_at_centre = 0.58 * math.sin(centre)  # 0.34 m to the side: would miss the chair
    assert post_at_centre > 0.3
    free = free_ahead(AgedReading(3, 0.58, 0.0, False), shape)
    assert free < 0.58  # the worst-case bearing (18 deg) puts it in the path


@pytest.mark.safety("SR-ZONE-04")
def test_an_invalid_segment_is_an_obstacle_touching_the_chair():
    shape = Shape.of(CIRCLE, 0.02)
    assert free_ahead(AgedReading(2, 0.0, 0.0, False), shape) < 0.02
    # ... which does not stop a turn on the spot of a round chair, nor backing away
    assert free_ahead(AgedReading(2, 0.0, 0.0, False), shape, v=0.0, w=0.5) == math.inf
    assert free_ahead(AgedReading(2, 0.0, 0.0, False), shape, v=-0.1, w=0.0) == math.inf


def test_a_free_segment_yields_no_points():
    pts, _ = geometry(Shape.of(CIRCLE)).points((AgedReading(2, 4.0, 0.0, True),))
    assert len(pts) == 0


@pytest.mark.safety("SR-ZONE-03")
def test_a_turned_heading_widens_the_window():
    g = geometry(Shape.of(CIRCLE))
    plain, _ = g.points((AgedReading(2, 1.0, 0.0, False),))
    wide, _ = g.points((AgedReading(2, 1.0, 0.2, False),))
    spread = lambda p: np.ptp(np.arctan2(p[:, 1] - 0.0, p[:, 0] - 0.2))  # noqa: E731
    assert spread(wide) == pytest.approx(spread(plain) + 0.4)


@pytest.mark.parametrize("footprint", [CIRCLE, RECT], ids=["circle", "rectangle"])
def test_the_points_are_each_readings_window_then_its_widened_edges_in_reading_order(footprint):
    """The points of several readings at once, against one reading at a time built from
    the windows (the order matters: a sweep reports the segment of the first point hit)."""
    shape = Shape.of(footprint, 0.05)
    step = math.radians(2.0)
    readings = (
        AgedReading(0, 0.8, 0.1, False),
        AgedReading(1, 3.9, 0.0, True),  # free: no points
        AgedReading(2, 0.0, 0.0, False),  # touching: the outline itself
        AgedReading(3, 1.3, 0.0, False),
        AgedReading(4, 0.05, 0.3, False),  # inside the outline on some bearings
    )
    mount = LASER.mount
    want_points, want_owners = [], []
    for r in readings:
        if r.free:
            continue
        w = segment_windows(LASER)[r.index]
        bearings = list(np.linspace(w.low, w.high, max(2, math.ceil((w.high - w.low) / step) + 1)))
        if r.widen > 0:
            bearings += [w.low - r.widen, w.high + r.widen]
        for b in bearings:
            reach = max(r.distance, float(shape.exit_distance(mount, np.array([b]))[0]))
            want_points.append((mount[0] + reach * math.cos(b), mount[1] + reach * math.sin(b)))
            want_owners.append(r.index)
    points, owners = geometry(shape).points(readings)
    np.testing.assert_allclose(points, np.array(want_points), rtol=0, atol=1e-12)
    assert owners.tolist() == want_owners


def test_path_poses_integrate_arcs_exactly():
    poses = path_poses(0.5, 0.5, 0.3, 0.01, 0.5)
    x, y, th = poses[-1]
    rho = 1.0
    assert x == pytest.approx(rho * math.sin(th))
    assert y == pytest.approx(rho * (1 - math.cos(th)))
    assert np.all(np.diff(poses[:, 2]) > 0)
    assert path_poses(0.0, 0.0, 0.3, 0.01, 0.5).shape == (1, 3)


def test_remembered_arcs_are_exactly_the_arcs_path_poses_computes():
    """Whatever the order of the lengths asked for (shorter ones are prefixes of a
    longer arc computed before), the same poses, bit for bit; the cache stays bounded."""
    rng = np.random.default_rng(7)
    paths = Paths(0.4, 0.02, 1.2, size=4)
    commands = [(0.0, 0.0), (0.3, 0.0), (0.5, -0.4), (-0.2, 0.3), (0.0, 0.6), (0.4, 1e-10)]
    for _ in range(300):
        v, w = commands[rng.integers(len(commands))]
        length = float(rng.uniform(0.0, 2.5))
        got = paths.poses(v, w, length)
        assert np.array_equal(got, path_poses(v, w, 0.4, 0.02, length))
        assert not got.flags.writeable
    assert len(paths) <= 4


def test_a_wall_ahead_is_hit_after_its_distance_minus_the_chair():
    shape = Shape.of(CIRCLE)
    pts = np.column_stack((np.full(21, 1.5), np.linspace(-1, 1, 21)))
    found = sweep(path_poses(0.5, 0.0, 0.3, 0.01, 3.0), pts, np.zeros(21), shape, 0.01)
    assert found.free == pytest.approx(1.2, abs=0.011)


def test_stopping_scale_stops_within_the_free_distance():
    for free in (0.1, 0.3, 0.6, 1.0):
        s = stopping_scale(0.6, 0.3, 0.3, free, 0.05, 0.22, 2.0, math.pi)
        travel = stopping_travel(0.6 * s, 0.3 * s, 0.3, 0.22, 2.0, math.pi)
        assert travel <= free - 0.05 + 1e-9
        if s < 1.0:
            assert travel == pytest.approx(free - 0.05)
    assert stopping_scale(0.6, 0.0, 0.3, 0.04, 0.05, 0.22, 2.0, math.pi) == 0.0
    assert stopping_scale(0.6, 0.0, 0.3, math.inf, 0.05, 0.22, 2.0, math.pi) == 1.0


def test_the_dead_daemon_term_is_in_the_stopping_travel():
    # v * T_timeout + v^2 / (2 a_hold) at 0.6 m/s: 0.12 + 0.09
    assert stopping_travel(0.6, 0.0, 0.3, 0.2, 2.0, math.pi) == pytest.approx(0.21)


VIEW = View(LASER.mount, math.pi / 2, 4.0)


@pytest.mark.safety("SR-BLIND-01")
@pytest.mark.parametrize(
    ("footprint", "v", "w", "blind"),
    [
        (CIRCLE, 0.3, 0.0, False),  # forward
        (CIRCLE, 0.3, 0.6, False),  # forward arc
        (CIRCLE, 0.0, 0.5, False),  # a round chair turning on the spot sweeps nothing new
        (CIRCLE, -0.2, 0.0, True),  # reversing into unseen space
        (RECT, 0.3, 0.0, False),
        (RECT, 0.0, 0.5, True),  # the tail swings out
        (RECT, 0.3, 0.6, True),
        (RECT, -0.2, 0.0, True),
    ],
)
def test_blind_motion_is_what_moves_the_tail_into_unseen_space(footprint, v, w, blind):
    shape = Shape.of(footprint)
    poses = path_poses(v, w, shape.bounding_radius, 0.02, 0.4)
    assert blind_motion(poses, tail_points(shape), shape, np.zeros((0, 3)), 0.02, VIEW) is blind


@pytest.mark.safety("SR-RETRACE-01")
def test_reversing_along_the_retrace_buffer_is_not_blind():
    shape = Shape.of(RECT)
    # footprints kept along the last metre behind the chair, every 5 cm
    behind = np.column_stack((-np.arange(0, 1.0, 0.05), np.zeros(20), np.zeros(20)))
    poses = path_poses(-0.2, 0.0, shape.bounding_radius, 0.02, 0.4)
    assert not blind_motion(poses, tail_points(shape), shape, behind, 0.02, VIEW)
    sideways = path_poses(-0.2, 0.4, shape.bounding_radius, 0.02, 0.4)
    assert blind_motion(sideways, tail_points(shape), shape, behind, 0.02, VIEW)


def _sweep_over_every_pose(poses, points, owners, shape, step):
    """The sweep as first written: every obstacle point at every pose, no pruning."""
    dx = points[None, :, 0] - poses[:, 0:1]
    dy = points[None, :, 1] - poses[:, 1:2]
    c, s = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
    depth = shape.depth(c * dx + s * dy, -s * dx + c * dy)
    start = np.maximum(depth[0], 0.0)
    hits = depth[1:] > start[None, :] + 0.005
    rows = np.flatnonzero(hits.any(axis=1))
    if len(rows) == 0:
        return (math.inf, None, math.inf)
    k = int(rows[0])
    col = int(np.flatnonzero(hits[k])[0])
    return (k * step, int(owners[col]), float(np.hypot(points[col, 0], points[col, 1])))


@pytest.mark.parametrize("footprint", [CIRCLE, RECT])
def test_the_pruned_sweep_finds_exactly_what_checking_every_pose_finds(footprint):
    # the sweep looks closely only at points within reach of the path (issue #9 E1, speed):
    # on random scenes and arcs — straight, nearly straight, tight, on the spot — its
    # result must be the full grid's, bit for bit, so decisions do not change
    rng = np.random.default_rng(2026)
    shape = Shape.of(footprint, 0.02)
    radius = shape.bounding_radius
    arcs = [(0.5, 0.0), (0.3, 1e-9), (0.3, 2e-7), (0.6, 0.05), (0.2, -0.7), (0.05, 0.8), (0.0, 0.5)]
    found = 0
    for _ in range(150):
        pts = rng.uniform(-2.0, 2.5, size=(int(rng.integers(1, 200)), 2))
        pts = pts[np.hypot(pts[:, 0], pts[:, 1]) > radius * rng.uniform(0.5, 1.1)]
        owners = rng.integers(0, 5, size=len(pts)).astype(float)
        for v, w in arcs:
            poses = path_poses(v, w, radius, 0.02, float(rng.uniform(0.1, 1.5)))
            got = sweep(poses, pts, owners, shape, 0.02)
            want = _sweep_over_every_pose(poses, pts, owners, shape, 0.02)
            assert (got.free, got.segment, got.range) == want
            found += want[1] is not None
    assert found > 100  # the scenes do collide, often


def _press_greedily(limit: float) -> float:
    """A driver that, tick after tick, picks the arc that presses a post beside the chair
    deepest while the sweep still allows it (5 cm short of its first collision, 1 cm a
    tick); the deepest the post gets into the real footprint, m (negative: clear)."""
    footprint, shape = Shape.of(CIRCLE), Shape.of(CIRCLE, 0.02)
    post = np.array([[0.0, -shape.radius]])  # touching the inflated outline, beside the axle
    deepest = -math.inf
    for _ in range(300):
        best = None
        for v, w in itertools.product((0.05, 0.15, 0.3), np.linspace(-1.0, 1.0, 21)):
            poses = path_poses(v, w, shape.radius, 0.002, 0.5)
            free = sweep(poses, post, np.zeros(1), shape, 0.002, limit).free
            go = min(free - 0.05, 0.01)
            if go <= 0:
                continue
            x, y, th = poses[min(int(go / 0.002), len(poses) - 1)]
            dx, dy = post[0, 0] - x, post[0, 1] - y
            moved = np.array(
                [[math.cos(th) * dx + math.sin(th) * dy, -math.sin(th) * dx + math.cos(th) * dy]]
            )
            depth = float(shape.depth(moved[:, 0], moved[:, 1])[0])
            if best is None or depth > best[0]:
                best = (depth, moved)
        if best is None:
            break
        post = best[1]
        deepest = max(deepest, float(footprint.depth(post[:, 0], post[:, 1])[0]))
    return deepest


@pytest.mark.safety("SR-ZONE-01")
def test_the_press_tolerance_does_not_ratchet_a_point_into_the_footprint():
    # issue #9 E1, review doubt (b): a point already inside the inflated outline may be
    # pressed PRESS_TOLERANCE further per sweep, and each tick starts from the depth
    # reached. Without a limit, arcs chosen tick after tick carry a post through the
    # 2 cm inflation into the chair itself (the old rule: 2.8 mm of contact) ...
    assert _press_greedily(math.inf) > 0.0
    # ... the envelope's limit (inflation - tolerance, 15 mm) keeps it 5 mm clear
    deepest = _press_greedily(0.02 - 0.005)
    assert -0.0051 < deepest < 0.0
