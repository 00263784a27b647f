"""Turning an evolution result into files: the Pareto set, and a plain export.

The Pareto set records each archive member's objective *means and spreads over several
evaluation seeds* (``reevaluations``, seeds derived from the run seed), not the single
evaluation it was selected on: a noisy problem flatters the lucky ones. A deterministic
problem (its registry entry says so: the MR-POMDP problems with exact values, the
benchmarks) is evaluated once, and its spread is 0. The re-evaluated members are filtered
again by constrained domination on their means (for a deterministic problem this changes
nothing). Constraint violations are averaged too; since violations are >= 0, a policy
that violated a constraint on any seed keeps a violation > 0, and the selector drops it.
"""

from __future__ import annotations

import csv
import datetime
import hashlib
import io
import json
import subprocess
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray, IntArray, SeedArray
from ..atomicfile import atomic_write
from ..errors import EvolutionError
from ..paretoset import QUANTILE_LEVELS, ParetoSet, Provenance
from .config import RunConfig
from .dominance import unique_nondominated
from .engine import derived_uint64
from .epsilon import epsilon_set
from .executors import Executor
from .problem import Problem
from .records import INITIAL, Offspring
from .runner import EvolutionResult

#: Scenarios every policy meets in each cross-check (raw and as deployed), by default.
CROSSCHECK_TRIALS = RunConfig.model_fields["crosscheck_trials"].default

# Purpose of re-evaluation seeds in the seed derivation (the engine uses 0-3 per run;
# re-evaluation is not part of any run, so it uses the run slot 2**31 - 1).
_REEVAL_RUN = 2**31 - 1


def reevaluate(
    problem: Problem,
    genomes: FloatArray,
    executor: Executor,
    *,
    seeds: int,
    seed: int,
    deterministic: bool,
    batch: int = 64,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Means and standard deviations of the objectives, and mean violations, of genomes.

    Args:
        problem: The problem (its workers hold it through ``executor``).
        genomes: (A, n) genomes.
        executor: Where to evaluate.
        seeds: Evaluation seeds per genome (ignored for a deterministic problem).
        seed: Run seed the evaluation seeds derive from.
        deterministic: The problem ignores seeds: evaluate each genome once.
        batch: Genomes per task.

    Returns:
        (A, M) means, (A, M) standard deviations (population, ddof 0), (A, C) mean
        violations.
    """
    count = 1 if deterministic else seeds
    a = genomes.shape[0]
    offspring = [
        Offspring(
            index=i * count + s,
            operator=INITIAL,
            genome=genomes[i],
            seed=derived_uint64(seed, _REEVAL_RUN, 0, i * count + s),
            parent_objectives=np.zeros((0, len(problem.objectives))),
            parent_violations=np.zeros((0, len(problem.constraints))),
            weights=np.zeros(len(problem.objectives)),
            ideal=np.zeros(len(problem.objectives)),
            nadir=np.zeros(len(problem.objectives)),
        )
        for i in range(a)
        for s in range(count)
    ]
    handles = [executor.submit(offspring[i : i + batch]) for i in range(0, len(offspring), batch)]
    outcomes = [o for handle in handles for o in handle.result()]
    values = np.array([o.values for o in outcomes]).reshape(a, count, len(problem.objectives))
    violations = np.array([o.violations for o in outcomes]).reshape(
        a, count, len(problem.constraints)
    )
    # Identical samples have spread 0 exactly (np.std of equal floats can round to 1e-17).
    spread = np.where(np.ptp(values, axis=1) == 0.0, 0.0, values.std(axis=1))
    return values.mean(axis=1), spread, violations.mean(axis=1)


@dataclass(frozen=True, eq=False)
class TrialStats:
    """Every policy's outcome over n trials, as a set records it."""

    means: FloatArray
    """(A, M) objective means."""
    spread: FloatArray
    """(A, M) standard deviations (population, ddof 0)."""
    quantiles: FloatArray
    """(A, M, 5) at :data:`~paretochair.policies.paretoset.QUANTILE_LEVELS`."""
    violations: FloatArray
    """(A, C) mean violations (> 0 iff violated in some trial)."""
    violated: FloatArray
    """(A, C) in how many trials each constraint was violated."""
    trials: int
    """n."""


def trial_stats(values: FloatArray, violations: FloatArray) -> TrialStats:
    """Statistics of per-trial values (A, n, M) and violations (A, n, C)."""
    spread = np.where(np.ptp(values, axis=1) == 0.0, 0.0, values.std(axis=1))
    quantiles = np.moveaxis(np.quantile(values, QUANTILE_LEVELS, axis=1), 0, -1)
    return TrialStats(
        means=values.mean(axis=1),
        spread=spread,
        quantiles=np.sort(quantiles, axis=2),  # float rounding must not unsort them
        violations=violations.mean(axis=1),
        violated=(violations > 0).sum(axis=1).astype(np.float64),
        trials=int(values.shape[1]),
    )


def evaluate_trials(problem: Problem, genomes: FloatArray, seeds: SeedArray) -> TrialStats:
    """Each genome once per seed (``problem`` runs one trial per seed), in this process.

    Row i*n + j of the batch is genome i on seeds[j]: every genome meets the same n
    scenarios, so policies compare on equal terms.
    """
    a, n = genomes.shape[0], seeds.shape[0]
    ev = problem.evaluate(np.repeat(genomes, n, axis=0), np.tile(seeds, a))
    m, c = len(problem.objectives), len(problem.constraints)
    return trial_stats(ev.values.reshape(a, n, m), ev.violations.reshape(a, n, c))


def noise_epsilon(stats: TrialStats, rows: IntArray) -> FloatArray | None:
    """The additive ε of a noisy problem's final set: twice the standard error of a mean.

    Per objective, twice the median (over ``rows``, the non-dominated candidates) of
    sd / sqrt(n) over the n re-evaluation trials: two policies closer than that are not
    told apart by the re-evaluation, so keeping both would keep noise (DESIGN.md §3,
    issue #12 item 8). Fixed before the final set is chosen, from the same trials; None
    when nothing varies (a noise-free problem: its own resolution, if any, applies).
    """
    if len(rows) == 0 or stats.trials < 2:
        return None
    se = np.median(stats.spread[rows], axis=0) / np.sqrt(stats.trials)
    if not np.all(se > 0):
        return None
    eps: FloatArray = 2.0 * se
    return eps


def shared_seeds(seed: int, purpose: int, count: int) -> SeedArray:
    """``count`` trial seeds of the run seed for a re-evaluation purpose (0: out of sample,
    1: the cross-checks' shared scenarios)."""
    return np.array(
        [derived_uint64(seed, _REEVAL_RUN, 1 + purpose, j) for j in range(count)], dtype=np.uint64
    )


def code_version() -> str:
    """paretochair's version, plus the git commit (and ``-dirty``) when run from a checkout."""
    try:
        version = metadata.version("paretochair")
    except metadata.PackageNotFoundError:
        version = "unknown"
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return version
    return f"{version}+g{commit[:12]}{'-dirty' if dirty else ''}" if commit else version


def build_pareto_set(
    problem: Problem,
    result: EvolutionResult,
    config: RunConfig,
    executor: Executor,
    *,
    deterministic: bool,
    crosscheck: Problem | None = None,
    fresh: Problem | None = None,
    as_deployed: Problem | None = None,
    deployed_constraints: frozenset[str] = frozenset(),
) -> ParetoSet:
    """The Pareto set of a result, re-evaluated, with provenance filled in.

    After re-evaluation and the constrained-domination filter, the set is thinned to
    ``config.max_policies`` (:func:`thin`), then, with a ``crosscheck`` problem (an
    independent evaluator, e.g. pymunk for the fast kernel), every kept policy is
    evaluated once more there (seed: the first re-evaluation seed). Its values are
    recorded in the provenance, and a constraint it violates makes the policy infeasible
    in the set too (violations are combined by maximum): a doubt in either evaluator
    is a violation.

    With ``fresh`` (the problem's variant that runs one trial per seed, for a problem
    evaluated on fixed scenarios) the set is built out of sample instead
    (:func:`out_of_sample_set`): the set records values over ``config.reevaluations``
    fresh scenarios with their spread, quantiles and violation counts, and the in- vs
    out-of-sample gap; the cross-checks (raw, and ``as_deployed``: the safety envelope in
    the loop) run on ``config.crosscheck_trials`` scenarios shared by every policy and
    backend.

    Raises:
        EvolutionError: if the problem's genomes are not policies (benchmarks) or the
            archive holds no solution.
    """
    if result.genomes.shape[0] == 0:
        raise EvolutionError("the archive is empty: nothing to write")
    if fresh is not None:
        return out_of_sample_set(
            problem,
            Archive(result.genomes, result.values, result.violations, result.reference_point),
            config,
            fresh,
            crosscheck=crosscheck,
            as_deployed=as_deployed,
            provenance=lambda extra: _provenance(problem, result, config, True, extra),
            deployed_constraints=deployed_constraints,
        )
    description = problem.describe()
    means, spreads, violations = reevaluate(
        problem,
        result.genomes,
        executor,
        seeds=config.reevaluations,
        seed=int(config.seed or 0),
        deterministic=deterministic,
    )
    signs = np.array([o.sign for o in problem.objectives])
    keep = unique_nondominated(means * signs, violations.sum(axis=1), config.duplicate_tolerance)
    if config.max_policies is not None:
        keep = keep[
            thin(
                means[keep] * signs,
                violations[keep].sum(axis=1),
                result.reference_point,
                config.max_policies,
            )
        ]
    violations = violations.copy()
    extra: dict[str, Any] = {}
    if crosscheck is not None:
        cross = crosscheck.evaluate(
            result.genomes[keep],
            np.array(
                [
                    derived_uint64(
                        int(config.seed or 0), _REEVAL_RUN, 0, int(i) * config.reevaluations
                    )
                    for i in keep
                ],
                dtype=np.uint64,
            ),
        )
        violations[keep] = np.maximum(violations[keep], cross.violations)
        extra["crosscheck"] = {
            "problem": crosscheck.describe().details,
            "values": cross.values.tolist(),
            "violations": cross.violations.tolist(),
            "max_abs_difference": np.abs(cross.values - means[keep]).max(axis=0).tolist(),
        }
    provenance = _provenance(problem, result, config, deterministic, extra)
    return ParetoSet(
        objectives=tuple(problem.objectives),
        spec=description.spec,
        params=result.genomes[keep],
        values=means[keep],
        spread=spreads[keep],
        constraints=tuple(problem.constraints),
        violations=violations[keep],
        control_period=description.control_period,
        limits=description.limits,
        provenance=provenance,
    )


def _provenance(
    problem: Problem,
    result: EvolutionResult,
    config: RunConfig,
    deterministic: bool,
    extra: dict[str, Any],
) -> Provenance:
    description = problem.describe()
    return Provenance(
        problem=problem.name,
        seed=config.seed,
        evaluations=result.evaluations,
        code_version=code_version(),
        created=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        world_sha256=description.source_sha256,
        config={
            **provenance_config(problem, result, config, deterministic=deterministic),
            **extra,
        },
    )


#: Out of sample, the archive is first thinned (in sample) to this many times
#: ``max_policies``, so that the policies the fresh scenarios drop leave enough behind.
_CANDIDATES_FACTOR = 3


@dataclass(frozen=True, eq=False)
class Archive:
    """What a set is built from: an archive's members with their in-sample values."""

    genomes: FloatArray
    """(A, n) genomes."""
    values: FloatArray
    """(A, M) objective values as evaluated during evolution (natural senses)."""
    violations: FloatArray
    """(A, C) their constraint violations."""
    reference_point: FloatArray
    """Hypervolume reference point (minimisation form)."""


def out_of_sample_set(
    problem: Problem,
    archive: Archive,
    config: RunConfig,
    fresh: Problem,
    *,
    crosscheck: Problem | None,
    as_deployed: Problem | None,
    provenance: Callable[[dict[str, Any]], Provenance],
    deployed_constraints: frozenset[str] = frozenset(),
) -> ParetoSet:
    """See :func:`build_pareto_set`: a problem on fixed scenarios, re-evaluated on fresh ones.

    ``provenance`` makes the set's provenance from what this adds to it (out-of-sample
    gap, cross-checks). As deployed, only the constraints named in
    ``deployed_constraints`` count (the envelope keeps the problem's own distance rules
    its way). The archive's values are the in-sample ones (the problem is
    deterministic).
    Candidates: the non-dominated archive thinned in sample to ``_CANDIDATES_FACTOR x
    max_policies``; each is evaluated on the same ``config.reevaluations`` fresh
    scenarios; the constrained-domination filter and the thinning then run on the
    out-of-sample means. A constraint violated in any trial leaves a mean violation > 0:
    infeasible.
    """
    description = problem.describe()
    seed = int(config.seed or 0)
    signs = np.array([o.sign for o in problem.objectives])
    in_values, in_violations = archive.values, archive.violations
    reference = archive.reference_point
    cand = unique_nondominated(
        in_values * signs, in_violations.sum(axis=1), config.duplicate_tolerance
    )
    if config.max_policies is not None:
        size = _CANDIDATES_FACTOR * config.max_policies
        cand = cand[thin(in_values[cand] * signs, in_violations[cand].sum(axis=1), reference, size)]
    stats = evaluate_trials(
        fresh, archive.genomes[cand], shared_seeds(seed, 0, config.reevaluations)
    )
    keep = unique_nondominated(
        stats.means * signs, stats.violations.sum(axis=1), config.duplicate_tolerance
    )
    noise = noise_epsilon(stats, keep) if config.epsilon_scale > 0 else None
    epsilon = None if noise is None else noise * config.epsilon_scale  # as --epsilon-scale says
    if epsilon is not None:
        keep = keep[
            epsilon_set(stats.means[keep] * signs, stats.violations[keep].sum(axis=1), epsilon)
        ]
    if config.max_policies is not None:
        keep = keep[
            thin(
                stats.means[keep] * signs,
                stats.violations[keep].sum(axis=1),
                reference,
                config.max_policies,
            )
        ]
    genomes = archive.genomes[cand[keep]]
    violations = stats.violations[keep].copy()
    gap = in_values[cand[keep]] - stats.means[keep]
    extra: dict[str, Any] = {
        "reevaluations": stats.trials,
        "epsilon": None if epsilon is None else epsilon.tolist(),
        "out_of_sample": {
            "trials": stats.trials,
            "in_sample_values": in_values[cand[keep]].tolist(),
            "mean_gap": gap.mean(axis=0).tolist(),
            "mean_abs_gap": np.abs(gap).mean(axis=0).tolist(),
            "candidates": len(cand),
        },
    }
    cross_seeds = shared_seeds(seed, 1, config.crosscheck_trials)
    checks: dict[str, Any] = {}
    others = [("raw", crosscheck), ("as_deployed", as_deployed)]
    checked = [("kernel", fresh), *others] if any(e is not None for _, e in others) else []
    for label, evaluator in checked:
        if evaluator is None:
            continue
        a, n = genomes.shape[0], len(cross_seeds)
        ev = evaluator.evaluate(np.repeat(genomes, n, axis=0), np.tile(cross_seeds, a))
        m, c = len(problem.objectives), len(problem.constraints)
        values3, viol3 = ev.values.reshape(a, n, m), ev.violations.reshape(a, n, c)
        if label in ("kernel", "raw"):  # a trial of the problem itself, as evolved
            violations = np.maximum(violations, viol3.max(axis=1))
        elif label == "as_deployed":
            # as deployed, the envelope keeps the distances; what counts is what the chair
            # did: a constraint of ``deployed_constraints`` (no goal, a contact)
            mask = np.array([c.name in deployed_constraints for c in problem.constraints])
            violations = np.maximum(violations, np.where(mask, viol3.max(axis=1), 0.0))
        checks[label] = {
            "problem": evaluator.describe().details,
            "values": values3.tolist(),
            "violations": viol3.tolist(),
            "median": np.median(values3, axis=1).tolist(),
        }
    if checks:
        extra["crosscheck"] = {"seeds": [int(s) for s in cross_seeds], **checks}
    return ParetoSet(
        objectives=tuple(problem.objectives),
        spec=description.spec,
        params=genomes,
        values=stats.means[keep],
        spread=stats.spread[keep],
        constraints=tuple(problem.constraints),
        violations=violations,
        control_period=description.control_period,
        limits=description.limits,
        provenance=provenance(extra),
        quantiles=stats.quantiles[keep],
        violated=stats.violated[keep],
        trials=stats.trials,
    )


def thin(
    objectives: FloatArray, violation: FloatArray, reference: FloatArray, size: int
) -> npt.NDArray[np.int64]:
    """Indices (ascending) of at most ``size`` points that keep the most hypervolume.

    Greedy: while too many remain, drop the point whose exclusive hypervolume
    contribution (moocore, against ``reference``, minimisation form) is smallest — ties
    to the highest index — recomputing after each removal. The best point on each
    objective is never dropped, so the set keeps its extremes (the paper's fastest and
    most frugal policies). Infeasible points (``violation > 0``) go first, most violating
    first, before any feasible one.
    """
    import moocore  # noqa: PLC0415 - only needed when thinning

    alive = list(range(objectives.shape[0]))
    feasible = violation <= 0
    protected = (
        {
            int(np.argmin(np.where(feasible, objectives[:, k], np.inf)))
            for k in range(objectives.shape[1])
        }
        if feasible.any()
        else set()
    )
    while len(alive) > size:
        bad = [i for i in alive if not feasible[i]]
        if bad:
            alive.remove(max(bad, key=lambda i: (violation[i], i)))
            continue
        contributions = np.asarray(moocore.hv_contributions(objectives[alive], ref=reference))
        order = sorted(range(len(alive)), key=lambda j: (contributions[j], -alive[j]))
        victim = next((alive[j] for j in order if alive[j] not in protected), None)
        if victim is None:  # only extremes left: more objectives than ``size``
            victim = alive[order[0]]
        alive.remove(victim)
    return np.asarray(sorted(alive), dtype=np.int64)


def provenance_config(
    problem: Problem, result: EvolutionResult, config: RunConfig, *, deterministic: bool
) -> dict[str, Any]:
    """What the set's provenance records besides its fixed fields (JSON-compatible)."""
    try:
        details = dict(problem.describe().details)
    except EvolutionError:
        details = {}
    return {
        "run": config.to_dict(),
        "problem": details,
        "deterministic": deterministic,
        "reevaluations": 1 if deterministic else config.reevaluations,
        "reference_point": [float(v) for v in result.reference_point],
        "hypervolume": float(result.hypervolume),
        "epsilon": None if result.epsilon is None else [float(e) for e in result.epsilon],
        "archive_size": int(
            (result.genomes if result.archive_genomes is None else result.archive_genomes).shape[0]
        ),
        "evaluations_made": int(result.evaluations_made),
        "runs": [
            {
                "run": r.run,
                "children": r.children,
                "evaluations": r.evaluations,
                "hypervolume": r.hypervolume,
                "stop": r.reason,
                "operators": {
                    name: {"share": share, "uses": use, "cost": cost}
                    for name, share, use, cost in zip(
                        r.operators, r.shares, r.uses, r.costs, strict=True
                    )
                },
            }
            for r in result.runs
        ],
    }


def export_archive(directory: str | Path, problem: Problem, result: EvolutionResult) -> list[Path]:
    """Write the merged archive as CSV (``X.csv``, ``F.csv``, ``G.csv``) and ``archive.npz``.

    ``X`` holds genomes (columns ``x0..``), ``F`` objective values in natural senses (one
    column per objective name), ``G`` constraint violations (one column per constraint
    name; only a header when there are none), all as evaluated during evolution (not
    re-evaluated). The npz holds the same arrays as ``X``, ``F`` and ``G`` plus
    ``objectives``, ``senses``, ``constraints`` and ``reference_point``. Each file is
    written atomically.
    """
    out = Path(directory)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise EvolutionError(f"{out}: cannot create the export directory: {err}") from err
    names = [o.name for o in problem.objectives]
    constraint_names = [c.name for c in problem.constraints]
    files = {
        "X.csv": _csv([f"x{i}" for i in range(result.genomes.shape[1])], result.genomes),
        "F.csv": _csv(names, result.values),
        "G.csv": _csv(constraint_names, result.violations),
    }
    written: list[Path] = []
    for name, text in files.items():
        atomic_write(out / name, text.encode("utf-8"), EvolutionError, "the export")
        written.append(out / name)
    buffer = io.BytesIO()
    np.savez(
        buffer,
        allow_pickle=False,
        X=result.genomes,
        F=result.values,
        G=result.violations,
        objectives=np.array(names, dtype=np.str_),
        senses=np.array([o.sense for o in problem.objectives], dtype=np.str_),
        constraints=np.array(constraint_names, dtype=np.str_),
        reference_point=result.reference_point,
    )
    atomic_write(out / "archive.npz", buffer.getvalue(), EvolutionError, "the export")
    written.append(out / "archive.npz")
    return written


def _csv(header: list[str], rows: FloatArray) -> str:
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        writer.writerow([repr(float(v)) for v in row])
    return text.getvalue()


def sha256_file(path: str | Path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
    except OSError as err:
        raise EvolutionError(f"{path}: cannot read: {err}") from err
    return digest.hexdigest()


def summary_json(result: EvolutionResult) -> str:
    """A one-object JSON summary of a result (for logs and the command line)."""
    return json.dumps(
        {
            "problem": result.problem,
            "archive": int(result.genomes.shape[0]),
            "hypervolume": result.hypervolume,
            "evaluations": result.evaluations,
            "runs": [{"run": r.run, "stop": r.reason, "children": r.children} for r in result.runs],
        }
    )
