"""The fast batched kernel: whole shuttle-run trials for many chairs as one compiled program.

This backend exists for evolution (DESIGN.md §5, §7): NSGA2-LS needs 2.5×10⁵ trials of
20,000 steps, 5×10⁹ chair-steps. It implements exactly the rules of
:mod:`paretochair.sim.shuttle` (sense, act, drive, move, contact, odometry/power, goal)
for B chairs at once, one chair per genome, in a numba ``@njit(parallel=True)`` loop over
chairs (``prange``); each chair runs its whole trial in one iteration, with its state in
locals. numba is imported here and nowhere else: the daemon runs with
``MemoryDenyWriteExecute`` and must never load a JIT, so this module is only imported
through the problem's lazy backend registry.

Why numba: the work per chair-step is branchy geometry over a few dozen rays and a handful
of obstacles, then a 4-unit RNN; a vectorised numpy formulation over (B, rays, obstacles)
spends its time in temporaries and cannot cull, while numba compiles the scalar loops
(the ray loops vectorise with AVX) and needs nothing outside the locked dependencies.

**Sense.** The laser origin is the mount point at the current pose; the direction of ray
k is (cos(θ + a_k), sin(θ + a_k)), formed by angle addition from the per-step cos θ,
sin θ and the precomputed cos a_k, sin a_k (two trig calls per step, not 2 per ray).
Axis-aligned boxes (:meth:`World.aabbs`) use the slab method with per-step inverse
directions; every other obstacle edge (rotated boxes, polygons, segments) a generic
ray-segment intersection. A ray reads the distance to the first obstacle edge it meets,
or ``range``; a laser whose origin is inside (or on) a box or polygon is blind and every
ray reads 0, as in the pymunk backend. Before the ray loop an obstacle is culled,
exactly (no ray could hit it), when it lies farther than ``range`` from the origin or,
for a field of view of at most 180°, wholly behind the origin (every ray has a positive
component along the heading). With range noise, ray k gets ``range_std · N(0, 1)`` and
is clipped to [0, range]; the observation is each segment's minimum.

**Act, drive, move** as the rules say; the RNN is :func:`policies.rnn.rnn_step` written
as scalar loops (sigmoid as ``1/(1 + e^{-x})``, equal to the numpy form within 1e-15).

**Contact.** The footprint at the attempted pose (after the move) *overlaps* an obstacle
when it touches or crosses one of its edges or its centre lies inside a box or polygon
(even-odd rule); a touch counts. For a circle: distance from the centre to an
axis-aligned box (clamped difference) or to an edge ≤ radius. For a rectangle: the
separating-axis test, non-strict, against each axis-aligned box (world axes and the
chair's axes) and each other edge (the chair's axes and the edge's normal). If the
attempted pose overlaps, the step is a contact step.

**Resolution: slide, never enter** (:func:`_resolve`). Every pose the kernel keeps is
free. On a contact step the *blocker* is the obstacle, among those the attempted pose
overlaps, that was nearest at the old pose, and n its separating normal there (the
separating axis of largest gap; for a circle the direction from its closest point to the
centre). The translation loses its component into the blocker beyond the old gap minus
:data:`SLIDE_MARGIN` (1 µm) and keeps its tangential part: the chair closes in on the
wall and slides along it, like a chair scraping a wall. If that pose still overlaps (a
second obstacle: a corner), the translation is refused; the new heading is kept whenever
the footprint there is free (always, for a circle about the axle). The applied
velocities are not zeroed (the wheels spin against the wall, as the rules' odometry and
power say), so a chair that keeps pushing is in contact every step until it turns away.
This departs from plain "refuse the translation": a chair that only refuses sticks to
any wall it grazes, which changed the lap count of 5 of 30 sample policies against
pymunk, two of them by 2 (measured); sliding matches pymunk's behaviour, whose collision
response lets the chair sink up to one step's travel into the wall and pushes it back
out along the normal in the next step (and, for a rectangle, also turns it, which the
kernel does not). The
backends therefore agree exactly on contact-free stretches and only statistically after
a contact (tests/sim/test_kernel.py says how closely).

**Noise.** Counter-based, so a chair's draws depend only on its seed and the step, never
on its position in the batch or the thread count: ``key = splitmix64(seed ^ SEED_SALT)``
and the j-th 64-bit draw of a chair is ``splitmix64(key + j · GOLDEN)`` (the splitmix64
finaliser of Steele, Lea & Flood 2014, applied to a Weyl sequence: a counter-based
generator whose state is the counter). Draws 2p and 2p + 1 (53-bit uniforms, the first in
(0, 1]) give normals 2p and 2p + 1 by Box–Muller (its cosine and sine outputs). With R
rays and P = ceil(R/2) + 1, step s uses normal 2·s·P + k for ray k and normals
2·s·P + 2(P - 1) and the next for odometry on v and ω (:func:`noise_normals` gives the
stream). Noise-free worlds draw nothing.

**Determinism.** float64 throughout, ``fastmath=False`` (no reassociation, no FMA
contraction), and no value ever crosses between chairs, so a chair's result is the same
bit for bit alone or at any place in a batch, with any thread count.

**Threads and processes.** Importing this module selects numba's fork-safe threading
layer (TBB if installed, else numba's workqueue; not GNU OpenMP, which kills a process
forked after a parallel launch) unless ``NUMBA_THREADING_LAYER`` is set, and launches
from several Python threads are serialised by a lock: the kernel may be used before the
evolution forks its worker pool, and from a threaded Dask worker.

Run ``python -m paretochair.sim.kernel --warm`` to compile (and cache) the kernel once.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar, cast

import numba as nb
import numpy as np
import numpy.typing as npt

from ..policies.rnn import RNNSpec
from .errors import SimError
from .shuttle import ShuttleRules, TrialBatch, policy_spec
from .world import Box, Segment, World, load_world, obstacle_edges

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
SeedArray = npt.NDArray[np.uint64]


_T = TypeVar("_T")
#: numba's thread pool size (NUMBA_NUM_THREADS; read once, the pool is fixed at start-up).
MAX_THREADS = int(vars(nb.config)["NUMBA_NUM_THREADS"])

# numba's default threading layer here is GNU OpenMP, which kills any process forked after
# a parallel launch ("fork() called from a process already using GNU OpenMP"): the
# evolution's local process pool forks. "forksafe" picks TBB if installed, else numba's
# own workqueue. The workqueue is not safe for concurrent launches from several Python
# threads (a Dask worker with nthreads > 1), so every launch also holds _LAUNCH; the
# kernel uses every core on its own, so serialising launches costs nothing. An explicit
# NUMBA_THREADING_LAYER is respected.
if "NUMBA_THREADING_LAYER" not in os.environ:
    vars(nb.config)["THREADING_LAYER"] = "forksafe"
_LAUNCH = threading.Lock()


def _fresh_lock_after_fork() -> None:
    """A child forked while another thread held the lock must not inherit it held."""
    global _LAUNCH  # noqa: PLW0603 (the lock is the module's, replaced only here)
    _LAUNCH = threading.Lock()


os.register_at_fork(after_in_child=_fresh_lock_after_fork)


class KernelInputError(SimError, ValueError):
    """The genomes, seeds or spec handed to the kernel do not fit the world."""


# ----------------------------------------------------------------------------- parameters
# Scalar parameters travel to the compiled code in one float64 vector; these are its slots
# (module constants, so numba folds them).
P_DT = 0
P_V_MAX = 1
P_OMEGA_MAX = 2
P_ACCEL = 3
P_ALPHA = 4
P_RANGE = 5
P_MOUNT_X = 6
P_MOUNT_Y = 7
P_RANGE_STD = 8
P_ODO_STD = 9
P_RECT = 10  # 1.0 for a rectangle footprint, 0.0 for a circle
P_RADIUS = 11
P_HALF_LEN = 12
P_HALF_WID = 13
P_START_X = 14
P_START_Y = 15
P_START_TH = 16
P_GOAL_X = 17
P_GOAL_Y = 18
P_GOAL_R = 19
P_POW_ALPHA = 20
P_POW_BETA = 21
P_HALF_PLANE_CULL = 22  # 1.0 when the field of view is at most 180 degrees
N_PARAMS = 23

#: Columns of a recorded trace (``trace``): pose, applied velocities, contact flag, laps,
#: accumulated power, then the observation (one column per segment).
TRACE_X, TRACE_Y, TRACE_THETA, TRACE_V, TRACE_OMEGA, TRACE_CONTACT, TRACE_LAPS = range(7)
TRACE_POWER = 7
TRACE_OBS = 8

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
#: XORed into every seed before hashing, so seed 0 does not start the Weyl sequence at 0.
SEED_SALT = np.uint64(0x5A17C4A1D0E5EED5)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_TWO_POW_M53 = 1.0 / 9007199254740992.0
_TWO_PI = 2.0 * math.pi
# A finite stand-in for 1/0 in the slab test: keeps 0 * (1/d) at 0 instead of NaN.
_BIG = 1e300

_F = TypeVar("_F", bound=Callable[..., Any])


def _jit(fn: _F) -> _F:
    """numba-compile ``fn``: cached, exact IEEE float64 (no fastmath), GIL released.

    ``error_model="numpy"`` gives IEEE results for x/0 instead of a zero check on every
    division (degenerate edges are dropped by :func:`compile_world`, so none is reached).
    """
    return cast(_F, nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")(fn))


def _pjit(fn: _F) -> _F:
    """Like :func:`_jit`, with ``prange`` loops run in parallel."""
    return cast(
        _F,
        nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", parallel=True)(fn),
    )


# ----------------------------------------------------------------------------- RNG
@_jit
def _splitmix64(z: np.uint64) -> np.uint64:
    z = (z ^ (z >> _S30)) * _MIX1
    z = (z ^ (z >> _S27)) * _MIX2
    return z ^ (z >> _S31)


@_jit
def _chair_key(seed: np.uint64) -> np.uint64:
    return _splitmix64(seed ^ SEED_SALT)


@_jit
def _normal_pair(key: np.uint64, pair: int) -> tuple[float, float]:
    """Standard normals 2·pair and 2·pair + 1 of a stream: both Box–Muller outputs of
    draws 2·pair and 2·pair + 1."""
    j = np.uint64(2 * pair)
    r1 = _splitmix64(key + j * _GOLDEN)
    r2 = _splitmix64(key + (j + np.uint64(1)) * _GOLDEN)
    u1 = 1.0 - float(r1 >> _S11) * _TWO_POW_M53  # (0, 1]: log never sees 0
    u2 = float(r2 >> _S11) * _TWO_POW_M53
    radius = math.sqrt(-2.0 * math.log(u1))
    return radius * math.cos(_TWO_PI * u2), radius * math.sin(_TWO_PI * u2)


# ----------------------------------------------------------------------------- policy
@_jit
def _sigmoid(x: float) -> float:
    if x >= 0.0:
        return 1.0 / (1.0 + math.exp(-x))
    e = math.exp(x)
    return e / (1.0 + e)


@_jit
def _rnn_step(
    w: FloatArray,
    n_hidden: int,
    n_in: int,
    n_out: int,
    z: FloatArray,
    h: FloatArray,
    h_new: FloatArray,
    out_low: FloatArray,
    out_span: FloatArray,
    action: FloatArray,
) -> None:
    """One step of :func:`policies.rnn.rnn_step` for one genome ``w``; writes h_new, action.

    ``z`` is already scaled and clipped to [0, 1]. Sums run in the order numpy's
    ``(w * x).sum(-1)`` uses for short rows (left to right), hidden then input part.
    """
    o_hz = n_hidden * n_hidden
    o_ah = o_hz + n_hidden * n_in
    for i in range(n_hidden):
        s_h = 0.0
        for j in range(n_hidden):
            s_h += w[i * n_hidden + j] * h[j]
        s_z = 0.0
        for j in range(n_in):
            s_z += w[o_hz + i * n_in + j] * z[j]
        h_new[i] = _sigmoid(s_h + s_z)
    for a in range(n_out):
        u = 0.0
        for j in range(n_hidden):
            u += w[o_ah + a * n_hidden + j] * h_new[j]
        action[a] = out_low[a] + out_span[a] * _sigmoid(u)


# ----------------------------------------------------------------------------- geometry
@_jit
def _cast(
    ox: float,
    oy: float,
    c: float,
    s: float,
    ray_ca: FloatArray,
    ray_sa: FloatArray,
    aabbs: FloatArray,
    edges: FloatArray,
    closed: IntArray,
    max_range: float,
    half_plane_cull: bool,
    dx: FloatArray,
    dy: FloatArray,
    ix: FloatArray,
    iy: FloatArray,
    out: FloatArray,
) -> None:
    """Ranges of every ray from origin (ox, oy), heading (c, s) = (cos θ, sin θ), into out.

    dx, dy, ix, iy are scratch arrays of the ray count (directions, inverse directions).
    An origin inside (or on) a box or polygon is blind: every ray reads 0.
    """
    n = ray_ca.shape[0]
    if closed.shape[0] > 0 and _inside_closed(ox, oy, edges, closed):
        for k in range(n):
            out[k] = 0.0
        return
    for k in range(n):
        ddx = c * ray_ca[k] - s * ray_sa[k]
        ddy = s * ray_ca[k] + c * ray_sa[k]
        dx[k] = ddx
        dy[k] = ddy
        ix[k] = 1.0 / ddx if ddx != 0.0 else _BIG
        iy[k] = 1.0 / ddy if ddy != 0.0 else _BIG
        out[k] = max_range
    r2 = max_range * max_range
    for j in range(aabbs.shape[0]):
        x0 = aabbs[j, 0] - ox
        y0 = aabbs[j, 1] - oy
        x1 = aabbs[j, 2] - ox
        y1 = aabbs[j, 3] - oy
        # Cull: nearest point of the box beyond range, or the whole box behind the origin.
        qx = max(x0, 0.0, -x1)
        qy = max(y0, 0.0, -y1)
        if qx == 0.0 and qy == 0.0:
            for k in range(n):
                out[k] = 0.0
            return
        if qx * qx + qy * qy > r2:
            continue
        if half_plane_cull and max(x0 * c, x1 * c) + max(y0 * s, y1 * s) < 0.0:
            continue
        for k in range(n):
            t1 = x0 * ix[k]
            t2 = x1 * ix[k]
            t3 = y0 * iy[k]
            t4 = y1 * iy[k]
            t_near = max(min(t1, t2), min(t3, t4))
            t_far = min(max(t1, t2), max(t3, t4))
            t = t_near if t_near >= 0.0 else t_far
            hit = t_far >= t_near and t_far >= 0.0
            out[k] = min(out[k], t) if hit else out[k]
    for j in range(edges.shape[0]):
        ax = edges[j, 0] - ox
        ay = edges[j, 1] - oy
        ex = edges[j, 2] - edges[j, 0]
        ey = edges[j, 3] - edges[j, 1]
        bx = ax + ex
        by = ay + ey
        if half_plane_cull and max(ax * c + ay * s, bx * c + by * s) < 0.0:
            continue
        el2 = ex * ex + ey * ey
        tq = min(max(-(ax * ex + ay * ey) / el2, 0.0), 1.0)
        px = ax + tq * ex
        py = ay + tq * ey
        if px * px + py * py > r2:
            continue
        t_num = ax * ey - ay * ex
        for k in range(n):
            # Branch-free, so the loop vectorises: a parallel ray (denom 0) gives an
            # infinite or NaN t and u, which fail the comparisons.
            inv = 1.0 / (dx[k] * ey - dy[k] * ex)
            t = t_num * inv
            u = (ax * dy[k] - ay * dx[k]) * inv
            hit = (t >= 0.0) & (u >= 0.0) & (u <= 1.0)
            out[k] = min(out[k], t) if hit else out[k]


@_jit
def _inside_closed(px: float, py: float, edges: FloatArray, closed: IntArray) -> bool:
    """True when (px, py) lies inside one of the closed obstacles (even-odd rule).

    ``closed`` rows are (first edge, edge count) into ``edges``.
    """
    for p in range(closed.shape[0]):
        inside = False
        for j in range(closed[p, 0], closed[p, 0] + closed[p, 1]):
            x0 = edges[j, 0]
            y0 = edges[j, 1]
            x1 = edges[j, 2]
            y1 = edges[j, 3]
            if (y0 > py) != (y1 > py) and px < x0 + (py - y0) * (x1 - x0) / (y1 - y0):
                inside = not inside
        if inside:
            return True
    return False


@_jit
def _circle_overlaps(
    px: float, py: float, radius: float, aabbs: FloatArray, edges: FloatArray, closed: IntArray
) -> bool:
    r2 = radius * radius
    for j in range(aabbs.shape[0]):
        qx = max(aabbs[j, 0] - px, 0.0, px - aabbs[j, 2])
        qy = max(aabbs[j, 1] - py, 0.0, py - aabbs[j, 3])
        if qx * qx + qy * qy <= r2:
            return True
    for j in range(edges.shape[0]):
        ax = edges[j, 0] - px
        ay = edges[j, 1] - py
        ex = edges[j, 2] - edges[j, 0]
        ey = edges[j, 3] - edges[j, 1]
        t = min(max(-(ax * ex + ay * ey) / (ex * ex + ey * ey), 0.0), 1.0)
        qx = ax + t * ex
        qy = ay + t * ey
        if qx * qx + qy * qy <= r2:
            return True
    return _inside_closed(px, py, edges, closed)


@_jit
def _rect_overlaps(
    px: float,
    py: float,
    c: float,
    s: float,
    hl: float,
    hw: float,
    aabbs: FloatArray,
    edges: FloatArray,
    closed: IntArray,
) -> bool:
    """Rectangle (half-length hl along (c, s), half-width hw) vs obstacles, by SAT."""
    ac = abs(c)
    as_ = abs(s)
    ext_x = hl * ac + hw * as_
    ext_y = hl * as_ + hw * ac
    for j in range(aabbs.shape[0]):
        x0 = aabbs[j, 0]
        y0 = aabbs[j, 1]
        x1 = aabbs[j, 2]
        y1 = aabbs[j, 3]
        if px - ext_x > x1 or px + ext_x < x0 or py - ext_y > y1 or py + ext_y < y0:
            continue
        bx = 0.5 * (x0 + x1) - px
        by = 0.5 * (y0 + y1) - py
        hx = 0.5 * (x1 - x0)
        hy = 0.5 * (y1 - y0)
        if abs(bx * c + by * s) > hl + hx * ac + hy * as_:
            continue
        if abs(-bx * s + by * c) > hw + hx * as_ + hy * ac:
            continue
        return True
    for j in range(edges.shape[0]):
        ax = edges[j, 0] - px
        ay = edges[j, 1] - py
        bx = edges[j, 2] - px
        by = edges[j, 3] - py
        pa = ax * c + ay * s
        pb = bx * c + by * s
        if min(pa, pb) > hl or max(pa, pb) < -hl:
            continue
        qa = -ax * s + ay * c
        qb = -bx * s + by * c
        if min(qa, qb) > hw or max(qa, qb) < -hw:
            continue
        nx = -(by - ay)
        ny = bx - ax
        if abs(ax * nx + ay * ny) > hl * abs(c * nx + s * ny) + hw * abs(-s * nx + c * ny):
            continue
        return True
    return _inside_closed(px, py, edges, closed)


@_jit
def _overlaps(
    px: float,
    py: float,
    theta: float,
    params: FloatArray,
    aabbs: FloatArray,
    edges: FloatArray,
    closed: IntArray,
) -> bool:
    if params[P_RECT] != 0.0:
        return _rect_overlaps(
            px,
            py,
            math.cos(theta),
            math.sin(theta),
            params[P_HALF_LEN],
            params[P_HALF_WID],
            aabbs,
            edges,
            closed,
        )
    return _circle_overlaps(px, py, params[P_RADIUS], aabbs, edges, closed)


#: Clearance a slide leaves between the footprint and the obstacle it slides along, m.
SLIDE_MARGIN = 1e-6


@_jit
def _circle_gap(
    px: float, py: float, qx: float, qy: float, radius: float
) -> tuple[float, float, float]:
    """(gap, nx, ny): clearance from the circle at p to the point q, and the unit normal
    from q to p."""
    dx = px - qx
    dy = py - qy
    d = math.sqrt(dx * dx + dy * dy)
    if d == 0.0:
        return -radius, 0.0, 0.0
    return d - radius, dx / d, dy / d


@_jit
def _rect_box_gap(
    px: float,
    py: float,
    c: float,
    s: float,
    hl: float,
    hw: float,
    x0: float,
    y0: float,
    x1: float,
    y1: float,
) -> tuple[float, float, float]:
    """(gap, nx, ny) of a rectangle against an axis-aligned box by SAT: the largest
    separation over the four axes (negative: the least overlap) and that axis, pointing
    from the box towards the rectangle."""
    ac = abs(c)
    as_ = abs(s)
    cx = 0.5 * (x0 + x1) - px
    cy = 0.5 * (y0 + y1) - py
    hx = 0.5 * (x1 - x0)
    hy = 0.5 * (y1 - y0)
    gap = abs(cx) - hx - (hl * ac + hw * as_)
    nx = -1.0 if cx > 0.0 else 1.0
    ny = 0.0
    g = abs(cy) - hy - (hl * as_ + hw * ac)
    if g > gap:
        gap = g
        nx = 0.0
        ny = -1.0 if cy > 0.0 else 1.0
    du = cx * c + cy * s
    g = abs(du) - hl - (hx * ac + hy * as_)
    if g > gap:
        gap = g
        sg = -1.0 if du > 0.0 else 1.0
        nx = sg * c
        ny = sg * s
    dw = -cx * s + cy * c
    g = abs(dw) - hw - (hx * as_ + hy * ac)
    if g > gap:
        gap = g
        sg = -1.0 if dw > 0.0 else 1.0
        nx = -sg * s
        ny = sg * c
    return gap, nx, ny


@_jit
def _rect_edge_gap(
    px: float,
    py: float,
    c: float,
    s: float,
    hl: float,
    hw: float,
    ax: float,
    ay: float,
    bx: float,
    by: float,
) -> tuple[float, float, float]:
    """(gap, nx, ny) of a rectangle against the segment a-b by SAT (see _rect_box_gap)."""
    ax -= px
    ay -= py
    bx -= px
    by -= py
    pa = ax * c + ay * s
    pb = bx * c + by * s
    gap = max(min(pa, pb) - hl, -hl - max(pa, pb))
    sg = -1.0 if pa + pb > 0.0 else 1.0
    nx = sg * c
    ny = sg * s
    qa = -ax * s + ay * c
    qb = -bx * s + by * c
    g = max(min(qa, qb) - hw, -hw - max(qa, qb))
    if g > gap:
        gap = g
        sg = -1.0 if qa + qb > 0.0 else 1.0
        nx = -sg * s
        ny = sg * c
    ex = bx - ax
    ey = by - ay
    el = math.sqrt(ex * ex + ey * ey)
    enx = -ey / el
    eny = ex / el
    dn = ax * enx + ay * eny
    g = abs(dn) - hl * abs(c * enx + s * eny) - hw * abs(-s * enx + c * eny)
    if g > gap:
        gap = g
        sg = -1.0 if dn > 0.0 else 1.0
        nx = sg * enx
        ny = sg * eny
    return gap, nx, ny


@_jit
def _gap(
    px: float,
    py: float,
    c: float,
    s: float,
    params: FloatArray,
    aabbs: FloatArray,
    edges: FloatArray,
    j: int,
) -> tuple[float, float, float]:
    """(gap, nx, ny) of the footprint at (px, py, heading (c, s)) against obstacle j:
    aabbs[j] for j < K, else edges[j - K]. gap <= 0 means they overlap or touch."""
    k = aabbs.shape[0]
    if params[P_RECT] != 0.0:
        hl = params[P_HALF_LEN]
        hw = params[P_HALF_WID]
        if j < k:
            return _rect_box_gap(
                px, py, c, s, hl, hw, aabbs[j, 0], aabbs[j, 1], aabbs[j, 2], aabbs[j, 3]
            )
        e = j - k
        return _rect_edge_gap(
            px, py, c, s, hl, hw, edges[e, 0], edges[e, 1], edges[e, 2], edges[e, 3]
        )
    r = params[P_RADIUS]
    if j < k:
        qx = min(max(px, aabbs[j, 0]), aabbs[j, 2])
        qy = min(max(py, aabbs[j, 1]), aabbs[j, 3])
        return _circle_gap(px, py, qx, qy, r)
    e = j - k
    ax = edges[e, 0]
    ay = edges[e, 1]
    ex = edges[e, 2] - ax
    ey = edges[e, 3] - ay
    t = min(max(((px - ax) * ex + (py - ay) * ey) / (ex * ex + ey * ey), 0.0), 1.0)
    return _circle_gap(px, py, ax + t * ex, ay + t * ey, r)


@_jit
def _resolve(
    x: float,
    y: float,
    th: float,
    nx: float,
    ny: float,
    nth: float,
    params: FloatArray,
    aabbs: FloatArray,
    edges: FloatArray,
    closed: IntArray,
) -> tuple[float, float, float]:
    """The pose after a contact step from the free pose (x, y, th) towards (nx, ny, nth).

    The *blocker* is the obstacle, among those the attempted pose overlaps, that was
    nearest at the old pose; n is its separating normal at the old pose (SAT axis of
    largest separation; for a circle, from the obstacle's closest point to the centre)
    and ``gap`` that separation. The translation's component along -n is cut to at most
    ``gap - SLIDE_MARGIN`` and its tangential part kept: the chair slides along the
    blocker and closes in on it, but never reaches it (moving along a separating axis's
    normal line keeps a convex obstacle at least as far). The first free pose of
    (slid position, new heading), (slid position, old heading) [rectangle only],
    (old position, new heading), (old position, old heading) is taken; the last is the
    old pose itself, free by induction.
    """
    co = math.cos(th)
    so = math.sin(th)
    cn = math.cos(nth)
    sn = math.sin(nth)
    best = math.inf
    bnx = 0.0
    bny = 0.0
    for j in range(aabbs.shape[0] + edges.shape[0]):
        g_new, _, _ = _gap(nx, ny, cn, sn, params, aabbs, edges, j)
        if g_new > 0.0:
            continue
        g_old, ex, ey = _gap(x, y, co, so, params, aabbs, edges, j)
        if g_old < best:
            best = g_old
            bnx = ex
            bny = ey
    tx = nx - x
    ty = ny - y
    into = tx * bnx + ty * bny
    if into < 0.0 and best < math.inf:
        allowed = max(best - SLIDE_MARGIN, 0.0)
        tx -= (into + min(-into, allowed)) * bnx
        ty -= (into + min(-into, allowed)) * bny
    sx = x + tx
    sy = y + ty
    if not _overlaps(sx, sy, nth, params, aabbs, edges, closed):
        return sx, sy, nth
    rect = params[P_RECT] != 0.0
    if rect and not _overlaps(sx, sy, th, params, aabbs, edges, closed):
        return sx, sy, th
    if not rect or not _overlaps(x, y, nth, params, aabbs, edges, closed):
        return x, y, nth
    return x, y, th


# ----------------------------------------------------------------------------- one trial
@_jit
def _trial(
    i: int,
    genome: FloatArray,
    seed: np.uint64,
    n_hidden: int,
    n_in: int,
    n_out: int,
    in_scale: FloatArray,
    out_low: FloatArray,
    out_span: FloatArray,
    seg_of_ray: IntArray,
    ray_ca: FloatArray,
    ray_sa: FloatArray,
    aabbs: FloatArray,
    edges: FloatArray,
    closed: IntArray,
    params: FloatArray,
    steps: int,
    record: FloatArray,
    do_record: bool,
    laps_out: IntArray,
    dist_out: FloatArray,
    contacts_out: IntArray,
    power_out: FloatArray,
) -> None:
    n_rays = ray_ca.shape[0]
    dx = np.empty(n_rays)
    dy = np.empty(n_rays)
    ix = np.empty(n_rays)
    iy = np.empty(n_rays)
    ranges = np.empty(n_rays)
    z = np.empty(n_in)
    h = np.zeros(n_hidden)
    h_new = np.empty(n_hidden)
    action = np.zeros(n_out)

    dt = params[P_DT]
    v_max = params[P_V_MAX]
    w_max = params[P_OMEGA_MAX]
    dv_max = params[P_ACCEL] * dt
    dw_max = params[P_ALPHA] * dt
    max_range = params[P_RANGE]
    mx = params[P_MOUNT_X]
    my = params[P_MOUNT_Y]
    range_std = params[P_RANGE_STD]
    odo_std = params[P_ODO_STD]
    goal_r2 = params[P_GOAL_R] * params[P_GOAL_R]
    pow_a = params[P_POW_ALPHA]
    pow_b = params[P_POW_BETA]
    cull = params[P_HALF_PLANE_CULL] != 0.0
    noisy_range = range_std > 0.0
    noisy_odo = odo_std > 0.0
    key = _chair_key(seed)
    pairs = (n_rays + 1) // 2 + 1  # normal pairs per step: the rays', then odometry's

    x = params[P_START_X]
    y = params[P_START_Y]
    th = params[P_START_TH]
    v = 0.0
    w = 0.0
    tx = params[P_GOAL_X]  # the current target: G first, then S, then G, ...
    ty = params[P_GOAL_Y]
    to_goal = True
    laps = 0
    contacts = 0
    power = 0.0

    for step in range(steps):
        c = math.cos(th)
        s = math.sin(th)
        # 1. Sense.
        _cast(
            x + mx * c - my * s,
            y + mx * s + my * c,
            c,
            s,
            ray_ca,
            ray_sa,
            aabbs,
            edges,
            closed,
            max_range,
            cull,
            dx,
            dy,
            ix,
            iy,
            ranges,
        )
        if noisy_range:
            base = step * pairs
            for k in range(0, n_rays, 2):
                z0, z1 = _normal_pair(key, base + k // 2)
                ranges[k] = min(max(ranges[k] + range_std * z0, 0.0), max_range)
                if k + 1 < n_rays:
                    ranges[k + 1] = min(max(ranges[k + 1] + range_std * z1, 0.0), max_range)
        for q in range(n_in):
            z[q] = max_range
        for k in range(n_rays):
            q = seg_of_ray[k]
            z[q] = min(z[q], ranges[k])
        if do_record:
            for q in range(n_in):
                record[i, step, TRACE_OBS + q] = z[q]
        for q in range(n_in):
            z[q] = min(max(z[q] * in_scale[q], 0.0), 1.0)
        # 2. Act.
        _rnn_step(genome, n_hidden, n_in, n_out, z, h, h_new, out_low, out_span, action)
        for j in range(n_hidden):
            h[j] = h_new[j]
        # 3. Drive (the rules' ramp).
        v = min(max(v + min(max(action[0] - v, -dv_max), dv_max), -v_max), v_max)
        w = min(max(w + min(max(action[1] - w, -dw_max), dw_max), -w_max), w_max)
        # 4. Move (semi-implicit Euler).
        nx = x + v * c * dt
        ny = y + v * s * dt
        nth = th + w * dt
        # 5. Contact, resolved by sliding along the obstacle (see _resolve).
        if _overlaps(nx, ny, nth, params, aabbs, edges, closed):
            contacts += 1
            in_contact = 1.0
            x, y, th = _resolve(x, y, th, nx, ny, nth, params, aabbs, edges, closed)
        else:
            in_contact = 0.0
            x = nx
            y = ny
            th = nth
        # 6. Odometry and power.
        v_meas = v
        w_meas = w
        if noisy_odo:
            z0, z1 = _normal_pair(key, step * pairs + pairs - 1)
            v_meas = v * (1.0 + odo_std * z0)
            w_meas = w * (1.0 + odo_std * z1)
        power += pow_a * abs(v_meas) + pow_b * abs(w_meas)
        # 7. Goal.
        gx = x - tx
        gy = y - ty
        if gx * gx + gy * gy <= goal_r2:
            laps += 1
            to_goal = not to_goal
            tx = params[P_GOAL_X] if to_goal else params[P_START_X]
            ty = params[P_GOAL_Y] if to_goal else params[P_START_Y]
        if do_record:
            record[i, step, TRACE_X] = x
            record[i, step, TRACE_Y] = y
            record[i, step, TRACE_THETA] = th
            record[i, step, TRACE_V] = v
            record[i, step, TRACE_OMEGA] = w
            record[i, step, TRACE_CONTACT] = in_contact
            record[i, step, TRACE_LAPS] = laps
            record[i, step, TRACE_POWER] = power

    laps_out[i] = laps
    dist_out[i] = math.sqrt((x - tx) * (x - tx) + (y - ty) * (y - ty))
    contacts_out[i] = contacts
    power_out[i] = power


@_pjit
def _run_batch(
    genomes: FloatArray,
    seeds: SeedArray,
    n_hidden: int,
    n_in: int,
    n_out: int,
    in_scale: FloatArray,
    out_low: FloatArray,
    out_span: FloatArray,
    seg_of_ray: IntArray,
    ray_ca: FloatArray,
    ray_sa: FloatArray,
    aabbs: FloatArray,
    edges: FloatArray,
    closed: IntArray,
    params: FloatArray,
    steps: int,
    record: FloatArray,
    do_record: bool,
    laps_out: IntArray,
    dist_out: FloatArray,
    contacts_out: IntArray,
    power_out: FloatArray,
) -> None:
    for i in nb.prange(genomes.shape[0]):
        _trial(
            i,
            genomes[i],
            seeds[i],
            n_hidden,
            n_in,
            n_out,
            in_scale,
            out_low,
            out_span,
            seg_of_ray,
            ray_ca,
            ray_sa,
            aabbs,
            edges,
            closed,
            params,
            steps,
            record,
            do_record,
            laps_out,
            dist_out,
            contacts_out,
            power_out,
        )


@_pjit
def _cast_poses(
    poses: FloatArray,
    ray_ca: FloatArray,
    ray_sa: FloatArray,
    aabbs: FloatArray,
    edges: FloatArray,
    closed: IntArray,
    params: FloatArray,
    out: FloatArray,
) -> None:
    n_rays = ray_ca.shape[0]
    mx = params[P_MOUNT_X]
    my = params[P_MOUNT_Y]
    cull = params[P_HALF_PLANE_CULL] != 0.0
    n = poses.shape[0]
    # Chunks of poses share scratch arrays (allocated once per chunk, as a trial does).
    chunk = 256
    for q in nb.prange((n + chunk - 1) // chunk):
        dx = np.empty(n_rays)
        dy = np.empty(n_rays)
        ix = np.empty(n_rays)
        iy = np.empty(n_rays)
        for p in range(q * chunk, min(n, (q + 1) * chunk)):
            c = math.cos(poses[p, 2])
            s = math.sin(poses[p, 2])
            _cast(
                poses[p, 0] + mx * c - my * s,
                poses[p, 1] + mx * s + my * c,
                c,
                s,
                ray_ca,
                ray_sa,
                aabbs,
                edges,
                closed,
                params[P_RANGE],
                cull,
                dx,
                dy,
                ix,
                iy,
                out[p],
            )


@_jit
def _overlaps_poses(
    poses: FloatArray,
    aabbs: FloatArray,
    edges: FloatArray,
    closed: IntArray,
    params: FloatArray,
    out: npt.NDArray[np.bool_],
) -> None:
    for p in range(poses.shape[0]):
        out[p] = _overlaps(poses[p, 0], poses[p, 1], poses[p, 2], params, aabbs, edges, closed)


@_jit
def _rnn_steps(
    genome: FloatArray,
    n_hidden: int,
    n_in: int,
    n_out: int,
    z: FloatArray,
    h: FloatArray,
    out_low: FloatArray,
    out_span: FloatArray,
    actions: FloatArray,
    states: FloatArray,
) -> None:
    for t in range(z.shape[0]):
        _rnn_step(genome, n_hidden, n_in, n_out, z[t], h, states[t], out_low, out_span, actions[t])
        h = states[t]


@_jit
def _normals(seed: np.uint64, out: FloatArray) -> None:
    key = _chair_key(seed)
    for p in range((out.shape[0] + 1) // 2):
        z0, z1 = _normal_pair(key, p)
        out[2 * p] = z0
        if 2 * p + 1 < out.shape[0]:
            out[2 * p + 1] = z1


# ----------------------------------------------------------------------------- Python side
@dataclass(frozen=True, eq=False)
class CompiledWorld:
    """A world flattened into the arrays the compiled code reads."""

    aabbs: FloatArray
    """(K, 4) axis-aligned boxes (xmin, ymin, xmax, ymax): the slab fast path."""
    edges: FloatArray
    """(E, 4) edges of every other obstacle (x0, y0, x1, y1), closed ones first."""
    closed: IntArray
    """(P, 2) (first edge, edge count) of each closed obstacle (rotated box, polygon)."""
    ray_ca: FloatArray
    """(R,) cosines of the ray angles in the chair frame."""
    ray_sa: FloatArray
    """(R,) sines of the ray angles in the chair frame."""
    seg_of_ray: IntArray
    """(R,) laser segment of each ray."""
    params: FloatArray
    """(N_PARAMS,) scalar parameters, see the ``P_*`` slots."""


def compile_world(world: World, rules: ShuttleRules | None = None) -> CompiledWorld:
    """Flatten a world (and the power constants of ``rules``) for the kernel."""
    rules = rules if rules is not None else ShuttleRules()
    closed_rows: list[tuple[float, float, float, float]] = []
    closed_index: list[tuple[int, int]] = []
    open_rows: list[tuple[float, float, float, float]] = []
    for ob in world.obstacles:
        if isinstance(ob, Box) and ob.axis_aligned:
            continue
        edges = [(*a, *b) for a, b in obstacle_edges(ob) if a != b]
        if isinstance(ob, Segment):
            open_rows.extend(edges)
        else:
            closed_index.append((len(closed_rows), len(edges)))
            closed_rows.extend(edges)
    laser = world.laser
    angles = laser.ray_angles()
    foot = world.chair.footprint
    params = np.zeros(N_PARAMS)
    params[P_DT] = world.control_period
    params[P_V_MAX] = world.chair.v_max
    params[P_OMEGA_MAX] = world.chair.omega_max
    params[P_ACCEL] = world.chair.accel_max
    params[P_ALPHA] = world.chair.alpha_max
    params[P_RANGE] = laser.range
    params[P_MOUNT_X], params[P_MOUNT_Y] = laser.mount
    params[P_RANGE_STD] = world.noise.range_std
    params[P_ODO_STD] = world.noise.odometry_std
    params[P_RECT] = 1.0 if foot.kind == "rectangle" else 0.0
    params[P_RADIUS] = foot.radius
    params[P_HALF_LEN] = foot.length / 2
    params[P_HALF_WID] = foot.width / 2
    params[P_START_X] = world.start.x
    params[P_START_Y] = world.start.y
    params[P_START_TH] = world.start.theta
    params[P_GOAL_X], params[P_GOAL_Y] = world.goal
    params[P_GOAL_R] = world.goal_radius
    params[P_POW_ALPHA] = rules.alpha
    params[P_POW_BETA] = rules.beta
    params[P_HALF_PLANE_CULL] = 1.0 if laser.fov <= math.pi else 0.0
    return CompiledWorld(
        aabbs=np.ascontiguousarray(world.aabbs(), dtype=np.float64),
        edges=np.array(closed_rows + open_rows, dtype=np.float64).reshape(-1, 4),
        closed=np.array(closed_index, dtype=np.int64).reshape(-1, 2),
        ray_ca=np.cos(angles),
        ray_sa=np.sin(angles),
        seg_of_ray=np.arange(laser.n_rays, dtype=np.int64) // laser.rays_per_segment,
        params=params,
    )


def _check_spec(world: World, spec: RNNSpec) -> None:
    if spec.n_inputs != world.laser.segments:
        raise KernelInputError(
            f"world {world.name!r}: the laser has {world.laser.segments} segments but the "
            f"RNN spec has {spec.n_inputs} inputs"
        )
    if spec.n_outputs != 2:
        raise KernelInputError(
            f"the shuttle-run RNN needs 2 outputs (v, omega), the spec has {spec.n_outputs}"
        )


def _check_batch(
    spec: RNNSpec, genomes: FloatArray, seeds: SeedArray
) -> tuple[FloatArray, SeedArray]:
    g = np.ascontiguousarray(genomes, dtype=np.float64)
    if g.ndim != 2 or g.shape[1] != spec.n_params:
        raise KernelInputError(
            f"genomes must have shape (B, {spec.n_params}) for this RNN spec, got {g.shape}"
        )
    if not np.all(np.isfinite(g)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(g), axis=1))[0])
        raise KernelInputError(f"genome row {bad} contains NaN or infinite weights")
    sd = np.asarray(seeds)
    if sd.shape != (g.shape[0],):
        raise KernelInputError(
            f"seeds must have shape ({g.shape[0]},), one per genome, got {sd.shape}"
        )
    if sd.dtype != np.uint64:
        raise KernelInputError(f"seeds must be numpy.uint64, got {sd.dtype}")
    return g, np.ascontiguousarray(sd)


def _simulate(
    world: World,
    spec: RNNSpec,
    genomes: FloatArray,
    rules: ShuttleRules,
    seeds: SeedArray,
    steps: int,
    record: FloatArray | None,
) -> TrialBatch:
    _check_spec(world, spec)
    g, sd = _check_batch(spec, genomes, seeds)
    cw = compile_world(world, rules)
    b = g.shape[0]
    laps = np.zeros(b, dtype=np.int64)
    dist = np.zeros(b)
    contacts = np.zeros(b, dtype=np.int64)
    power = np.zeros(b)
    rec = record if record is not None else np.zeros((1, 1, 1))
    with _LAUNCH:
        _run_batch(
            g,
            sd,
            spec.n_hidden,
            spec.n_inputs,
            spec.n_outputs,
            np.ascontiguousarray(spec.input_scale),
            np.ascontiguousarray(spec.output_low),
            np.ascontiguousarray(spec.output_span),
            cw.seg_of_ray,
            cw.ray_ca,
            cw.ray_sa,
            cw.aabbs,
            cw.edges,
            cw.closed,
            cw.params,
            steps,
            rec,
            record is not None,
            laps,
            dist,
            contacts,
            power,
        )
    return TrialBatch(laps=laps, final_distance=dist, contact_steps=contacts, power=power)


class KernelBackend:
    """The fast batched backend (:class:`paretochair.sim.shuttle.Backend`).

    Args:
        threads: numba threads to use for a run (None: numba's current setting). The
            result does not depend on it.
    """

    name = "kernel"
    """Registry name."""

    def __init__(self, threads: int | None = None) -> None:
        if threads is not None and not 1 <= threads <= MAX_THREADS:
            raise KernelInputError(f"threads must be in [1, {MAX_THREADS}], got {threads}")
        self.threads = threads

    def run(
        self,
        world: World,
        spec: RNNSpec,
        genomes: FloatArray,
        rules: ShuttleRules,
        seeds: SeedArray,
    ) -> TrialBatch:
        """Run one trial of ``rules.steps`` steps per genome row; ``seeds[i]`` seeds row i."""
        return self._with_threads(
            lambda: _simulate(world, spec, genomes, rules, seeds, rules.steps, None)
        )

    def trace(
        self,
        world: World,
        spec: RNNSpec,
        genomes: FloatArray,
        rules: ShuttleRules,
        seeds: SeedArray,
    ) -> tuple[TrialBatch, FloatArray]:
        """Like :meth:`run`, also returning every step's state, (B, steps, 8 + segments).

        Columns: ``TRACE_X, TRACE_Y, TRACE_THETA`` (pose after the step),
        ``TRACE_V, TRACE_OMEGA`` (applied velocities), ``TRACE_CONTACT`` (1.0 on a
        contact step), ``TRACE_LAPS``, ``TRACE_POWER`` (accumulated), then from
        ``TRACE_OBS`` the observation the policy saw at that step (raw metres). The
        trace takes B · steps · (8 + segments) · 8 bytes: it is for short diagnostic
        runs and the agreement tests, not for evolution.
        """
        b = np.asarray(genomes).shape[0] if np.ndim(genomes) == 2 else 0
        record = np.zeros((b, rules.steps, TRACE_OBS + world.laser.segments))
        batch = self._with_threads(
            lambda: _simulate(world, spec, genomes, rules, seeds, rules.steps, record)
        )
        return batch, record

    def _with_threads(self, fn: Callable[[], _T]) -> _T:
        if self.threads is None:
            return fn()
        before = nb.get_num_threads()
        nb.set_num_threads(self.threads)
        try:
            return fn()
        finally:
            nb.set_num_threads(before)


def cast_rays(world: World, poses: npt.ArrayLike) -> FloatArray:
    """Every ray's range (N, R) at poses (N, 3) = (x, y, θ), noise-free, as the kernel sees."""
    p = np.ascontiguousarray(poses, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise KernelInputError(f"poses must have shape (N, 3), got {p.shape}")
    cw = compile_world(world)
    out = np.empty((p.shape[0], cw.ray_ca.shape[0]))
    with _LAUNCH:
        _cast_poses(p, cw.ray_ca, cw.ray_sa, cw.aabbs, cw.edges, cw.closed, cw.params, out)
    return out


def footprint_overlaps(world: World, poses: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """Whether the footprint at each pose (N, 3) overlaps or touches an obstacle."""
    p = np.ascontiguousarray(poses, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise KernelInputError(f"poses must have shape (N, 3), got {p.shape}")
    cw = compile_world(world)
    out = np.zeros(p.shape[0], dtype=np.bool_)
    _overlaps_poses(p, cw.aabbs, cw.edges, cw.closed, cw.params, out)
    return out


def rnn_rollout(
    spec: RNNSpec, genome: npt.ArrayLike, observations: npt.ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """The kernel's RNN over a sequence of raw observations (T, Z) from a zero state.

    Returns (actions (T, A), hidden states (T, H)); for checking against
    :class:`paretochair.policies.rnn.RNNPolicy`.
    """
    g = np.ascontiguousarray(genome, dtype=np.float64)
    spec.split(g)
    obs = np.asarray(observations, dtype=np.float64)
    if obs.ndim != 2 or obs.shape[1] != spec.n_inputs:
        raise KernelInputError(
            f"observations must have shape (T, {spec.n_inputs}), got {obs.shape}"
        )
    z = np.ascontiguousarray(np.clip(obs * spec.input_scale, 0.0, 1.0))
    actions = np.empty((obs.shape[0], spec.n_outputs))
    states = np.empty((obs.shape[0], spec.n_hidden))
    _rnn_steps(
        g,
        spec.n_hidden,
        spec.n_inputs,
        spec.n_outputs,
        z,
        np.zeros(spec.n_hidden),
        np.ascontiguousarray(spec.output_low),
        np.ascontiguousarray(spec.output_span),
        actions,
        states,
    )
    return actions, states


def noise_normals(seed: int | np.uint64, count: int) -> FloatArray:
    """Normals 0 .. count-1 of the noise stream of a chair seeded ``seed``.

    With R rays and P = ceil(R / 2) + 1, step s uses normals 2·s·P + k for ray k and
    2·s·P + 2(P - 1), + 1 for odometry on v and ω (see the module docstring).
    """
    if count < 0:
        raise KernelInputError(f"count must be >= 0, got {count}")
    out = np.empty(count)
    _normals(np.uint64(seed), out)
    return out


def warm() -> None:
    """Compile every kernel entry point (once; later processes load numba's cache)."""
    world = load_world("shuttle-run")
    spec = policy_spec(world, n_hidden=1)
    genomes = np.zeros((1, spec.n_params))
    seeds = np.zeros(1, dtype=np.uint64)
    KernelBackend().trace(world, spec, genomes, ShuttleRules(steps=1), seeds)
    start = np.array([[world.start.x, world.start.y, world.start.theta]])
    cast_rays(world, start)
    footprint_overlaps(world, start)
    rnn_rollout(spec, genomes[0], np.zeros((1, spec.n_inputs)))
    noise_normals(0, 1)


def main(argv: list[str] | None = None) -> int:
    """``python -m paretochair.sim.kernel --warm``: compile and cache the kernel."""
    ap = argparse.ArgumentParser(prog="python -m paretochair.sim.kernel", description=main.__doc__)
    ap.add_argument("--warm", action="store_true", help="compile every entry point and exit")
    args = ap.parse_args(argv)
    if args.warm:
        warm()
        where = os.environ.get("NUMBA_CACHE_DIR", "next to the source")
        print(f"numba kernel compiled (cache: {where})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
