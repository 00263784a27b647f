"""Free space on a grid, and cost-to-go fields toward a point: how a person finds the way.

:class:`ClearanceGrid` samples the world on a square grid: each cell centre's distance to
the nearest obstacle edge, negative inside a box or polygon. :class:`NavigationField`
holds the cost-to-go to a target over the cells a chair of a given half-width can pass
(Dijkstra on the 8-connected grid, each move's length weighted up where clearance is
below a preferred value, so routes keep to the middle of corridors), and follows it
downhill to give an aim point ahead of the chair. The scripted joystick user steers by
it; the world tests use it to show that every shipped course is passable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..policies.arrays import FloatArray, IntArray
from .errors import SimError
from .world import Point, Segment, World

#: The 8 neighbour offsets (row, column) of a cell.
_NEIGHBOURS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


@dataclass(frozen=True, eq=False)
class ClearanceGrid:
    """Distance from each cell centre to the nearest obstacle (negative inside one)."""

    x0: float
    """x of column 0's centre, m."""
    y0: float
    """y of row 0's centre, m."""
    cell: float
    """Cell size, m."""
    clearance: FloatArray
    """(rows, columns) distance to the nearest edge, m; negative inside an obstacle."""

    @classmethod
    def of(cls, world: World, cell: float = 0.05) -> ClearanceGrid:
        """Sample ``world`` over the bounding box of its obstacles."""
        if not (math.isfinite(cell) and cell > 0):
            raise SimError(f"grid cell size must be > 0, got {cell!r}")
        edges = world.edges()
        xmin, xmax = float(edges[:, [0, 2]].min()), float(edges[:, [0, 2]].max())
        ymin, ymax = float(edges[:, [1, 3]].min()), float(edges[:, [1, 3]].max())
        xs = np.arange(xmin + cell / 2, xmax, cell)
        ys = np.arange(ymin + cell / 2, ymax, cell)
        px, py = np.meshgrid(xs, ys)
        dist = np.full(px.shape, math.inf)
        for x0, y0, x1, y1 in edges.tolist():
            dist = np.minimum(dist, _distance_to_segment(px, py, x0, y0, x1, y1))
        inside = np.zeros(px.shape, dtype=bool)
        for ob in world.obstacles:
            if isinstance(ob, Segment):
                continue
            inside |= _inside(px, py, ob.vertices())
        return cls(float(xs[0]), float(ys[0]), cell, np.where(inside, -dist, dist))

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns)."""
        rows, cols = self.clearance.shape
        return int(rows), int(cols)

    def index(self, x: float, y: float) -> tuple[int, int] | None:
        """(row, column) of the cell holding (x, y), or None outside the grid."""
        col = round((x - self.x0) / self.cell)
        row = round((y - self.y0) / self.cell)
        rows, cols = self.shape
        if 0 <= row < rows and 0 <= col < cols:
            return row, col
        return None

    def centre(self, row: int, col: int) -> Point:
        """Centre of a cell, m."""
        return self.x0 + col * self.cell, self.y0 + row * self.cell


def _distance_to_segment(
    px: FloatArray, py: FloatArray, x0: float, y0: float, x1: float, y1: float
) -> FloatArray:
    dx, dy = x1 - x0, y1 - y0
    t = np.clip(((px - x0) * dx + (py - y0) * dy) / max(dx * dx + dy * dy, 1e-300), 0.0, 1.0)
    out: FloatArray = np.hypot(px - (x0 + t * dx), py - (y0 + t * dy))
    return out


def _inside(px: FloatArray, py: FloatArray, vertices: list[Point]) -> npt.NDArray[np.bool_]:
    """Even-odd point-in-polygon test for every grid point."""
    inside = np.zeros(px.shape, dtype=bool)
    for (xa, ya), (xb, yb) in zip(vertices, vertices[1:] + vertices[:1], strict=True):
        if ya == yb:
            continue
        crosses = (ya > py) != (yb > py)
        x_at = xa + (py - ya) * (xb - xa) / (yb - ya)
        inside ^= crosses & (px < x_at)
    return inside


def _nearest_true(
    mask: npt.NDArray[np.bool_], idx: tuple[int, int] | None, k: int
) -> tuple[int, int] | None:
    """``idx`` if ``mask`` holds there, else the nearest such cell within ``k`` cells."""
    if idx is None:
        return None
    if mask[idx]:
        return idx
    r0, c0 = max(0, idx[0] - k), max(0, idx[1] - k)
    rows, cols = np.nonzero(mask[r0 : idx[0] + k + 1, c0 : idx[1] + k + 1])
    if rows.size == 0:
        return None
    best = int(np.argmin((rows + r0 - idx[0]) ** 2 + (cols + c0 - idx[1]) ** 2))
    return int(rows[best]) + r0, int(cols[best]) + c0


class NavigationField:
    """Cost-to-go to a target over the cells a chair can pass, and its downhill route.

    Args:
        grid: the world's clearance grid.
        target: where to go, m.
        half_width: the chair's half-width; a cell is passable when its clearance is at
            least this plus ``margin``.
        margin: extra clearance, m.
        preferred_clearance: moves through cells with less clearance than this cost up
            to ``1 + detour_weight`` times their length.
        detour_weight: how much longer a route may be to keep its preferred clearance.

    Raises:
        SimError: if no passable cell lies within 0.5 m of the target (a target the chair
            can only just reach, e.g. close to a wall, is routed to its nearest passable
            cell).
    """

    def __init__(
        self,
        grid: ClearanceGrid,
        target: Point,
        half_width: float,
        *,
        margin: float = 0.05,
        preferred_clearance: float = 0.9,
        detour_weight: float = 4.0,
    ) -> None:
        self.grid = grid
        self.target = target
        clear = grid.clearance
        passable = clear >= half_width + margin
        start = _nearest_true(passable, grid.index(*target), round(0.5 / grid.cell))
        if start is None:
            raise SimError(
                f"navigation target ({target[0]:.3f}, {target[1]:.3f}) is not within 0.5 m "
                "of space the chair can pass"
            )
        rows, cols = grid.shape
        ids = np.arange(rows * cols).reshape(rows, cols)
        weight = 1.0 + detour_weight * np.clip(
            (preferred_clearance - clear) / preferred_clearance, 0.0, 1.0
        )
        src: list[IntArray] = []
        dst: list[IntArray] = []
        cost: list[FloatArray] = []
        for dr, dc in _NEIGHBOURS:
            r0, r1 = max(0, -dr), rows - max(0, dr)
            c0, c1 = max(0, -dc), cols - max(0, dc)
            a = (slice(r0, r1), slice(c0, c1))
            b = (slice(r0 + dr, r1 + dr), slice(c0 + dc, c1 + dc))
            ok = passable[a] & passable[b]
            src.append(ids[a][ok])
            dst.append(ids[b][ok])
            length = grid.cell * math.hypot(dr, dc)
            cost.append(length * 0.5 * (weight[a][ok] + weight[b][ok]))
        # scipy only here: a simulated chair without a scripted user (`paretochair sim run`
        # under the VM tier) then starts without its ~300 modules
        from scipy.sparse import coo_array  # noqa: PLC0415
        from scipy.sparse.csgraph import dijkstra  # noqa: PLC0415

        graph = coo_array(
            (np.concatenate(cost), (np.concatenate(src), np.concatenate(dst))),
            shape=(rows * cols, rows * cols),
        ).tocsr()
        dist = dijkstra(graph, directed=False, indices=int(ids[start]))
        self.cost_to_go: FloatArray = np.asarray(dist, dtype=np.float64).reshape(rows, cols)
        """(rows, columns) route cost from each cell to the target (inf: cut off)."""
        self._next = self._downhill(ids)

    def _downhill(self, ids: IntArray) -> IntArray:
        """For each cell, the flat index of its cheapest neighbour (itself at a minimum)."""
        rows, cols = self.grid.shape
        padded = np.pad(self.cost_to_go, 1, constant_values=math.inf)
        best_cost = self.cost_to_go.copy()
        best = ids.copy()
        for dr, dc in _NEIGHBOURS:
            shifted = padded[1 + dr : 1 + dr + rows, 1 + dc : 1 + dc + cols]
            better = shifted < best_cost
            best_cost = np.where(better, shifted, best_cost)
            neighbour = np.clip(ids + dr * cols + dc, 0, rows * cols - 1)
            best = np.where(better, neighbour, best)
        return best

    def reachable(self, point: Point) -> bool:
        """True when ``point`` lies in a cell connected to the target."""
        idx = self.grid.index(*point)
        return idx is not None and math.isfinite(self.cost_to_go[idx])

    def _nearest_connected(self, point: Point, window: float = 0.4) -> tuple[int, int] | None:
        """The point's cell if connected, else the cheapest connected cell near it."""
        idx = self.grid.index(*point)
        if idx is None:
            return None
        if math.isfinite(self.cost_to_go[idx]):
            return idx
        k = max(1, round(window / self.grid.cell))
        r0, c0 = max(0, idx[0] - k), max(0, idx[1] - k)
        patch = self.cost_to_go[r0 : idx[0] + k + 1, c0 : idx[1] + k + 1]
        if not np.any(np.isfinite(patch)):
            return None
        r, c = np.unravel_index(int(np.argmin(patch)), patch.shape)
        return r0 + int(r), c0 + int(c)

    def aim(self, point: Point, lookahead: float) -> Point | None:
        """The route point about ``lookahead`` metres downhill from ``point``.

        From a cell the chair cannot pass (e.g. it grazes a wall) the route starts at the
        cheapest passable cell within 0.4 m. Returns None when there is none (outside
        the course, or cut off from the target); the target itself once it is near.
        """
        idx = self._nearest_connected(point)
        if idx is None:
            return None
        cols = self.grid.shape[1]
        flat = idx[0] * cols + idx[1]
        travelled = 0.0
        nxt = self._next.reshape(-1)
        while travelled < lookahead:
            step = int(nxt[flat])
            if step == flat:
                return self.target
            dr, dc = step // cols - flat // cols, step % cols - flat % cols
            travelled += self.grid.cell * math.hypot(dr, dc)
            flat = step
        return self.grid.centre(flat // cols, flat % cols)
