"""Pictures: the course with a run's trajectory, and speed over time (paper Fig. 6, 9).

matplotlib is imported inside the functions, with the non-interactive Agg backend, so
importing this module costs nothing and works without a display.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import SimError
from .trajectory import Trajectory
from .world import Box, Polygon, Segment, World

if TYPE_CHECKING:
    from matplotlib.axes import Axes


def _pyplot() -> Any:
    # imported here, not at the top: drawing is optional and matplotlib is slow to import
    try:
        import matplotlib  # noqa: PLC0415

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt  # noqa: PLC0415
    except ImportError as err:  # pragma: no cover - matplotlib is a dependency
        raise SimError(f"drawing needs matplotlib: {err}") from err
    return plt


def draw_world(ax: Axes, world: World) -> None:
    """Obstacles (grey), S and G with the goal radius, the chair's footprint at S."""
    from matplotlib.patches import Circle, Rectangle  # noqa: PLC0415
    from matplotlib.patches import Polygon as PolygonPatch  # noqa: PLC0415

    for ob in world.obstacles:
        if isinstance(ob, Segment):
            ax.plot([ob.a[0], ob.b[0]], [ob.a[1], ob.b[1]], color="0.25", lw=2.5, zorder=2)
        elif isinstance(ob, Box | Polygon):
            ax.add_patch(
                PolygonPatch(ob.vertices(), closed=True, fc="0.6", ec="0.25", lw=1, zorder=2)
            )
    s, (gx, gy), r = world.start, world.goal, world.goal_radius
    for (x, y), label, colour in (((s.x, s.y), "S", "tab:green"), ((gx, gy), "G", "tab:red")):
        ax.add_patch(Circle((x, y), r, fc=colour, alpha=0.15, ec=colour, ls="--", zorder=1))
        ax.text(x, y, label, ha="center", va="center", fontsize=14, weight="bold", color=colour)
    fp = world.chair.footprint
    if fp.kind == "circle":
        ax.add_patch(Circle((s.x, s.y), fp.radius, fill=False, ec="tab:green", lw=1, zorder=3))
    else:
        c, sn = math.cos(s.theta), math.sin(s.theta)
        corner = (
            s.x - c * fp.length / 2 + sn * fp.width / 2,
            s.y - sn * fp.length / 2 - c * fp.width / 2,
        )
        ax.add_patch(
            Rectangle(
                corner,
                fp.length,
                fp.width,
                angle=math.degrees(s.theta),
                fill=False,
                ec="tab:green",
                lw=1,
                zorder=3,
            )
        )
    edges = world.edges()
    xs, ys = edges[:, [0, 2]], edges[:, [1, 3]]
    pad = 0.3
    ax.set_xlim(float(xs.min()) - pad, float(xs.max()) + pad)
    ax.set_ylim(float(ys.min()) - pad, float(ys.max()) + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def render_course(
    world: World,
    out: str | Path,
    trajectory: Trajectory | None = None,
    *,
    title: str | None = None,
    dpi: int = 120,
) -> Path:
    """Write a PNG of the course, and of a trajectory coloured by speed with a colour bar.

    Contact steps are marked with red crosses.

    Raises:
        SimError: if the file cannot be written.
    """
    plt = _pyplot()
    from matplotlib.collections import LineCollection  # noqa: PLC0415

    edges = world.edges()
    width = float(np.ptp(edges[:, [0, 2]])) + 0.6
    height = float(np.ptp(edges[:, [1, 3]])) + 0.6
    scale = 9.0 / max(width, height)
    fig, ax = plt.subplots(figsize=(max(4.0, width * scale + 2.0), max(3.0, height * scale + 1.0)))
    try:
        draw_world(ax, world)
        label = title or world.name
        if trajectory is not None and len(trajectory) > 1:
            points = np.stack([trajectory.x, trajectory.y], axis=1)
            segs = np.stack([points[:-1], points[1:]], axis=1)
            speed = np.abs(trajectory.v[1:])
            v_top = max(world.chair.v_max, float(speed.max()))
            lines = LineCollection(list(segs), cmap="viridis", lw=2, zorder=4)
            lines.set_array(speed)
            lines.set_clim(0.0, v_top)
            ax.add_collection(lines)
            fig.colorbar(lines, ax=ax, label="speed (m/s)", shrink=0.8)
            hits = trajectory.contact
            if np.any(hits):
                ax.plot(trajectory.x[hits], trajectory.y[hits], "x", color="red", ms=4, zorder=5)
            label += (
                f" — {trajectory.laps} laps, {trajectory.contact_steps} contact steps, "
                f"{trajectory.t[-1]:.0f} s"
            )
        ax.set_title(label)
        return _save(fig, out, dpi)
    finally:
        plt.close(fig)


def render_speed(
    trajectory: Trajectory,
    out: str | Path,
    *,
    smooth_s: float = 5.0,
    title: str | None = None,
    dpi: int = 120,
    switches: Sequence[tuple[float, str]] = (),
) -> Path:
    """Write a PNG of translational speed over time, raw and smoothed (paper Fig. 9).

    Args:
        trajectory: the run.
        out: PNG path.
        smooth_s: width of the moving-average window, s.
        switches: (time s, label) of policy changes, drawn as labelled dashed lines.
        title: figure title (default: the world's name).
        dpi: resolution.
    """
    plt = _pyplot()
    if len(trajectory) < 2:
        raise SimError("a speed plot needs a trajectory of at least two samples")
    fig, ax = plt.subplots(figsize=(9.0, 3.5))
    try:
        t, v = trajectory.t, trajectory.v
        ax.plot(t, v, color="0.7", lw=0.8, label="speed")
        dt = trajectory.control_period or float(t[1] - t[0])
        width = max(1, round(smooth_s / dt))
        if width > 1 and len(v) >= width:
            smoothed = np.convolve(v, np.ones(width) / width, mode="valid")
            first = (width - 1) // 2  # centred window: no lag behind the raw speed
            ax.plot(
                t[first : first + len(smoothed)],
                smoothed,
                color="tab:blue",
                lw=2,
                label=f"{smooth_s:g} s moving average",
            )
        for lap_t in t[1:][np.diff(trajectory.lap) > 0]:
            ax.axvline(lap_t, color="tab:red", lw=0.6, alpha=0.5)
        for switch_t, label in switches:
            ax.axvline(switch_t, color="black", lw=1.2, ls="--")
            ax.annotate(
                label,
                (switch_t, 1.0),
                xycoords=("data", "axes fraction"),
                xytext=(3, -12),
                textcoords="offset points",
                fontsize=8,
            )
        ax.set_xlabel("time (s)")
        ax.set_ylabel("speed (m/s)")
        ax.set_xlim(float(t[0]), float(t[-1]))
        ax.set_title(title or f"{trajectory.world} — speed (red lines: goals reached)")
        # below the axes, so it never hides the trace or the switch labels
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2, frameon=False)
        return _save(fig, out, dpi)
    finally:
        plt.close(fig)


def _save(fig: Any, out: str | Path, dpi: int) -> Path:
    path = Path(out)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=dpi, bbox_inches="tight", format="png")
    except OSError as err:
        raise SimError(f"{path}: cannot write picture: {err}") from err
    return path
