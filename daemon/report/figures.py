"""Figures shared by the report's experiments: curves over evaluations, shares, EAFs."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.patches import Rectangle

from ...policies.arrays import FloatArray
from .document import subplots
from .runs import RunOutcome

#: Points of the common evaluation grid the runs' curves are interpolated on.
GRID = 60


def _grid(runs: Sequence[RunOutcome]) -> FloatArray:
    top = max(float(r.curve[-1, 0]) for r in runs)
    return np.linspace(0.0, top, GRID)


def plot_curves(groups: Mapping[str, Sequence[RunOutcome]], title: str) -> Any:
    """Hypervolume over evaluations: per group the median and IQR band over its runs."""
    fig, ax = subplots(figsize=(7, 4.2))
    for label, runs in groups.items():
        if not runs:
            continue
        grid = _grid(runs)
        ys = np.array([np.interp(grid, r.curve[:, 0], r.curve[:, 1], left=0.0) for r in runs])
        q1, q2, q3 = np.percentile(ys, [25, 50, 75], axis=0)
        (line,) = ax.plot(grid, q2, label=f"{label} ({len(runs)} runs)")
        ax.fill_between(grid, q1, q3, color=line.get_color(), alpha=0.2)
    ax.set_xlabel("evaluations")
    ax.set_ylabel("hypervolume")
    ax.set_title(title)
    ax.legend(fontsize=8)
    return fig


def plot_shares(runs: Sequence[RunOutcome], title: str) -> Any:
    """Operator budget shares over evaluations: the median over runs per operator."""
    fig, ax = subplots(figsize=(7, 3.5))
    grid = _grid(runs)
    for j, name in enumerate(runs[0].operators):
        ys = np.array([np.interp(grid, r.shares[:, 0], r.shares[:, 1 + j]) for r in runs])
        ax.plot(grid, np.median(ys, axis=0), label=name)
    ax.set_ylim(0, 1)
    ax.set_xlabel("evaluations")
    ax.set_ylabel("selection share")
    ax.set_title(title)
    ax.legend(fontsize=8)
    return fig


def plot_eaf(
    surfaces: Mapping[str, FloatArray],
    difference: FloatArray,
    labels: tuple[str, str],
    title: str,
) -> Any:
    """Left: the attainment surfaces (rows f1, f2, percentile) per algorithm; right: the
    EAF difference as rectangles, ours − theirs (red: ours attains more often)."""
    fig, (left, right) = subplots(1, 2, figsize=(11, 4.2))
    styles = {0: "-", 1: "--"}
    for k, (label, eaf) in enumerate(surfaces.items()):
        for pct in np.unique(eaf[:, 2]):
            pts = eaf[eaf[:, 2] == pct]
            order = np.argsort(pts[:, 0])
            left.step(
                pts[order, 0],
                pts[order, 1],
                where="post",
                linestyle=styles[k % 2],
                label=f"{label} {pct:.0f} %",
            )
    left.set_xlabel("−laps")
    left.set_ylabel("power (minimised)")
    left.set_title(title)
    left.legend(fontsize=7)
    if len(difference):
        top = max(float(np.max(np.abs(difference[:, 4]))), 1e-9)
        for x1, y1, x2, y2, d in difference:
            colour = (
                (1.0, 0.0, 0.0, 0.15 + 0.6 * d / top)
                if d > 0
                else (0.0, 0.0, 1.0, 0.15 - 0.6 * d / top)
            )
            right.add_patch(
                Rectangle((x1, y1), x2 - x1, y2 - y1, facecolor=colour, edgecolor="none")
            )
        finite = difference[:, :4][np.isfinite(difference[:, :4])]
        if finite.size:
            right.set_xlim(
                np.nanmin(difference[:, [0, 2]][np.isfinite(difference[:, [0, 2]])]),
                np.nanmax(difference[:, [0, 2]][np.isfinite(difference[:, [0, 2]])]),
            )
            right.set_ylim(
                np.nanmin(difference[:, [1, 3]][np.isfinite(difference[:, [1, 3]])]),
                np.nanmax(difference[:, [1, 3]][np.isfinite(difference[:, [1, 3]])]),
            )
    right.set_xlabel("−laps")
    right.set_ylabel("power (minimised)")
    right.set_title(f"EAF difference: red {labels[0]} better, blue {labels[1]} better")
    return fig
