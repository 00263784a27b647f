"""The report's statistics: rank tests with Holm's correction, effect sizes, bootstrap CIs.

Every resampling takes an explicit :class:`numpy.random.Generator`; the indicators
(hypervolume, additive ε, empirical attainment functions) are moocore's.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import moocore
import numpy as np
import numpy.typing as npt
from scipy.stats import bootstrap, mannwhitneyu

from ...policies.arrays import FloatArray

#: Resamples of every bootstrap confidence interval.
RESAMPLES = 2000
#: Confidence level of every interval.
CONFIDENCE = 0.95


def median_iqr(values: npt.ArrayLike) -> tuple[float, float]:
    """(median, interquartile range) of ``values``."""
    x = np.asarray(values, dtype=np.float64)
    q1, q2, q3 = np.percentile(x, [25, 50, 75])
    return float(q2), float(q3 - q1)


def a12(x: npt.ArrayLike, y: npt.ArrayLike) -> float:
    """Vargha–Delaney A12: the chance that a draw from ``x`` exceeds one from ``y``
    (ties count one half); 0.5 is no effect, 0.71 and above a large one."""
    a, b = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if a.size == 0 or b.size == 0:
        raise ValueError("A12 needs two non-empty samples")
    greater = (a[:, None] > b[None, :]).sum()
    ties = (a[:, None] == b[None, :]).sum()
    return float((greater + 0.5 * ties) / (a.size * b.size))


def holm(p_values: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values (family-wise error), in the input's order."""
    p = np.asarray(p_values, dtype=np.float64)
    m = p.size
    order = np.argsort(p, kind="stable")
    adjusted = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        adjusted[i] = running
    return [float(v) for v in adjusted]


@dataclass(frozen=True)
class Comparison:
    """Two samples of one indicator (larger is better), compared."""

    label: str
    """What is compared, e.g. ``anthrax 2 nodes: hypervolume``."""
    ours: tuple[float, ...]
    """NSGA2-LS's values, one per seed."""
    theirs: tuple[float, ...]
    """The other algorithm's values, one per seed."""
    p: float
    """Two-sided Mann–Whitney U p-value (before correction)."""
    a12: float
    """Vargha–Delaney A12 of ours over theirs."""
    p_holm: float = float("nan")
    """The p-value after Holm's correction over the report's family of comparisons."""


def compare(label: str, ours: Sequence[float], theirs: Sequence[float]) -> Comparison:
    """Mann–Whitney (two-sided) and A12 of ``ours`` against ``theirs``."""
    x, y = np.asarray(ours, dtype=np.float64), np.asarray(theirs, dtype=np.float64)
    if np.ptp(np.concatenate([x, y])) == 0:
        p = 1.0  # identical samples: no evidence of a difference (scipy would warn)
    else:
        p = float(mannwhitneyu(x, y, alternative="two-sided").pvalue)
    return Comparison(label, tuple(map(float, x)), tuple(map(float, y)), p, a12(x, y))


def with_holm(comparisons: Sequence[Comparison]) -> list[Comparison]:
    """The comparisons with their Holm-corrected p-values filled in."""
    adjusted = holm([c.p for c in comparisons])
    return [
        Comparison(c.label, c.ours, c.theirs, c.p, c.a12, p_holm)
        for c, p_holm in zip(comparisons, adjusted, strict=True)
    ]


def bootstrap_ci(
    values: npt.ArrayLike,
    statistic: Callable[[FloatArray], float],
    rng: np.random.Generator,
) -> tuple[float, float]:
    """Percentile bootstrap CI of ``statistic`` over one sample (scipy's bootstrap)."""
    x = np.asarray(values, dtype=np.float64)
    if x.size < 2 or np.ptp(x) == 0:
        value = float(statistic(x))
        return value, value
    res = bootstrap(
        (x,),
        statistic,
        n_resamples=RESAMPLES,
        confidence_level=CONFIDENCE,
        method="percentile",
        vectorized=False,
        rng=rng,
    )
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def median_ci(values: npt.ArrayLike, rng: np.random.Generator) -> tuple[float, float, float]:
    """(median, CI low, CI high) by the percentile bootstrap."""
    x = np.asarray(values, dtype=np.float64)
    low, high = bootstrap_ci(x, lambda s: float(np.median(s)), rng)
    return float(np.median(x)), low, high


def slope_ci(
    samples_x: Sequence[npt.ArrayLike],
    samples_y: Sequence[npt.ArrayLike],
    rng: np.random.Generator,
) -> tuple[float, float, float, float]:
    """Least-squares line through the per-group means, with a bootstrap CI of its slope.

    Each group (a policy's repetitions) is resampled with replacement on its own, the
    means recomputed and the line refitted. Returns (slope, intercept, CI low, CI high).
    """
    xs = [np.asarray(v, dtype=np.float64) for v in samples_x]
    ys = [np.asarray(v, dtype=np.float64) for v in samples_y]
    mx = np.array([v.mean() for v in xs])
    my = np.array([v.mean() for v in ys])
    slope, intercept = np.polyfit(mx, my, 1)
    slopes = np.empty(RESAMPLES)
    for b in range(RESAMPLES):
        bx, by = np.empty(len(xs)), np.empty(len(ys))
        for g, (vx, vy) in enumerate(zip(xs, ys, strict=True)):
            pick = rng.integers(0, vx.size, vx.size)
            bx[g], by[g] = vx[pick].mean(), vy[pick].mean()
        slopes[b] = np.polyfit(bx, by, 1)[0]
    tail = 100 * (1 - CONFIDENCE) / 2
    low, high = np.percentile(slopes, [tail, 100 - tail])
    return float(slope), float(intercept), float(low), float(high)


def hypervolume(points: npt.ArrayLike, reference: npt.ArrayLike) -> float:
    """moocore's hypervolume of the points that dominate ``reference`` (minimisation)."""
    f = np.asarray(points, dtype=np.float64)
    ref = np.asarray(reference, dtype=np.float64)
    if f.size == 0:
        return 0.0
    inside = f[np.all(f < ref, axis=1)]
    return float(moocore.hypervolume(inside, ref=ref)) if len(inside) else 0.0


def epsilon_additive(points: npt.ArrayLike, reference_set: npt.ArrayLike) -> float:
    """moocore's additive ε of ``points`` to ``reference_set`` (minimisation; smaller is better)."""
    return float(moocore.epsilon_additive(np.asarray(points), ref=np.asarray(reference_set)))


def nondominated(points: npt.ArrayLike) -> FloatArray:
    """The non-dominated rows (minimisation), duplicates removed."""
    f = np.unique(np.asarray(points, dtype=np.float64), axis=0)
    if len(f) == 0:
        return f
    out: FloatArray = f[moocore.is_nondominated(f)]
    return out


def attainment(fronts: Sequence[npt.ArrayLike], percentiles: Sequence[float]) -> FloatArray:
    """moocore's EAF of several runs' 2-objective fronts at ``percentiles``
    (rows: f1, f2, percentile)."""
    points, sets = _stacked(fronts)
    out: FloatArray = moocore.eaf(points, sets, percentiles=list(percentiles))
    return out


def attainment_difference(
    ours: Sequence[npt.ArrayLike], theirs: Sequence[npt.ArrayLike]
) -> FloatArray:
    """moocore's EAF difference as rectangles (x1, y1, x2, y2, ours − theirs)."""
    a, sa = _stacked(ours)
    b, sb = _stacked(theirs)
    out: FloatArray = moocore.eafdiff(
        np.column_stack([a, sa]), np.column_stack([b, sb]), rectangles=True
    )
    return out


def _stacked(fronts: Sequence[npt.ArrayLike]) -> tuple[FloatArray, npt.NDArray[np.int64]]:
    arrays = [np.asarray(f, dtype=np.float64).reshape(-1, 2) for f in fronts]
    sets = np.concatenate([np.full(len(f), i + 1, dtype=np.int64) for i, f in enumerate(arrays)])
    return np.vstack(arrays), sets
