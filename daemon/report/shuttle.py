"""The shuttle-run experiments (paper §4.2–4.3, Figs. 7 and 8, §4.3's transfer) and their
statistics (issue #15 items 3, 4, 6 and the shuttle-run part of 7).

The fronts are the **shipped sets, loaded, not re-evolved** (each is the paper's whole
budget, 2.5 × 10⁵ evaluations, once per formulation): ``shuttle-run-paper.json`` (the
paper's formulation) and ``shuttle-run.json`` (the deployable one the chair drives).
Both are re-evaluated in the paper's measure — legs and Σ(5|v| + 5|ω|) over a
20,000-step trial on the noise-free course, on the fast kernel — so that they share an
axis. The policies A, B and C are the selector's picks at the preference targets of
:data:`TARGETS`, stated before the run.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from ...policies.arrays import FloatArray
from ...policies.evolve.config import RunConfig
from ...policies.evolve.registry import ProblemOptions
from ...policies.paretoset import ParetoSet
from ...policies.rnn import RNNSpec
from ...policies.selector import NearestSelector
from ...policies.setfile import read_set
from ...sim.kernel import TRACE_V, KernelBackend
from ...sim.problem import ShuttleRunProblem
from ...sim.pymunk_backend import PymunkBackend
from ...sim.shuttle import DEPLOYABLE, ShuttleRules
from ...sim.world import Box, Obstacle, World, load_world
from ..problems import default_registry
from .budget import Budgets
from .document import Document, subplots
from .figures import plot_curves, plot_eaf, plot_shares
from .record import ExperimentRecord, metered
from .runs import RunOutcome, run_nsga2, run_nsga2ls
from .stats import (
    Comparison,
    attainment,
    attainment_difference,
    compare,
    median_ci,
    median_iqr,
    nondominated,
)

#: A, B, C: the preference targets (normalised, 1 = best) the selector picks them at,
#: stated before any run: careful (power first), balanced, aggressive (laps first) — the
#: daemon's default presets, in the paper's letters.
TARGETS: dict[str, dict[str, float]] = {
    "A (careful)": {"laps": 0.0, "power": 1.0},
    "B (balanced)": {"laps": 0.5, "power": 0.5},
    "C (aggressive)": {"laps": 1.0, "power": 0.0},
}
#: The sensitivity band around each target (every coordinate moved by ± this).
BAND = 0.1
#: The paper's numbers: the most laps on its front, its real-robot median speeds
#: (Fig. 8) and laps in three minutes (§4.3).
PAPER_MAX_LAPS = 13
PAPER_MEDIANS = {"A (careful)": 0.23, "B (balanced)": 0.34, "C (aggressive)": 0.42}
PAPER_LAPS_3MIN = {"A (careful)": 2.0, "B (balanced)": 2.6, "C (aggressive)": 2.83}
#: The paper's trial: 20,000 iterations, "about 15 minutes in real time".
PAPER_TRIAL_MINUTES = 15.0
#: Seeds: the trials of the speed distributions, the transfer test and its course.
SPEED_SEED = 8_000
TRANSFER_SEED = 6_000
#: The perturbed course: obstacles moved by at most this (m), the corridor's width scaled
#: by a factor drawn in [1 − CORRIDOR, 1 + CORRIDOR], and the actuation gains lowered.
MOVE_MAX = 0.3
CORRIDOR = 0.1
LOWER_GAIN = (0.7, 0.9)
#: The other shipped world of the transfer test (given the noisy course's noise model).
OTHER_WORLD = "pillar-room"
#: The formulations the evolution statistics run, with their problem options and their
#: shipped set.
FORMULATIONS: dict[str, dict[str, object]] = {
    "shuttle-run": {"contacts_as_constraint": True},
    "shuttle-run-deployable": {},
}
#: NSGA2-LS's greedy local search is held at this share of the budget on the shuttle-run,
#: as for the shipped deployable set (adapted shares gave it 95 % and a one-point archive
#: after 25,000 evaluations, bench/bench_aos.py).
LOCAL_SEARCH_SHARE = 0.1
SHIPPED = {"shuttle-run": "shuttle-run-paper.json", "shuttle-run-deployable": "shuttle-run.json"}


def shipped(name: str) -> ParetoSet:
    """A shipped set of ``paretochair.sim`` (``shuttle-run.json``, ``shuttle-run-paper.json``)."""
    return read_set(Path(str(resources.files("paretochair.sim").joinpath("sets", name))))


def _target_for(pset: ParetoSet, target: Mapping[str, float]) -> dict[str, float]:
    """The target on this set's objectives: ``power`` is its power objective, anything
    else (contacts) is asked at its best."""
    out = {}
    for name in pset.objective_names:
        if name == "laps":
            out[name] = target["laps"]
        elif name.startswith("power"):
            out[name] = target["power"]
        else:
            out[name] = 1.0
    return out


def picks(pset: ParetoSet) -> dict[str, tuple[int, list[int]]]:
    """Per letter: the pick at the target, and the distinct picks within ± :data:`BAND`."""
    selector = NearestSelector()
    out = {}
    for letter, target in TARGETS.items():
        centre = selector.select(pset, _target_for(pset, target)).index
        around = set()
        for dl in (-BAND, 0.0, BAND):
            for dp in (-BAND, 0.0, BAND):
                moved = {
                    "laps": float(np.clip(target["laps"] + dl, 0, 1)),
                    "power": float(np.clip(target["power"] + dp, 0, 1)),
                }
                around.add(selector.select(pset, _target_for(pset, moved)).index)
        out[letter] = (centre, sorted(around))
    return out


@dataclass(frozen=True, eq=False)
class PaperMeasure:
    """A set's policies on the noise-free course under the paper's rules, one trial each."""

    legs: FloatArray
    """Goals reached in 20,000 steps."""
    contacts: FloatArray
    """Steps in contact."""
    power: FloatArray
    """Σ 5|v| + 5|ω| over the trial."""
    mean_speed: FloatArray
    """Mean applied forward speed = path length / trial time, m/s."""


def paper_measure(pset: ParetoSet, world: World) -> PaperMeasure:
    """Re-evaluate every policy of ``pset`` in the paper's measure on the kernel."""
    spec = pset.spec
    if not isinstance(spec, RNNSpec):
        raise TypeError("the shuttle-run sets are RNN sets")
    rules = ShuttleRules()
    seeds = np.zeros(len(pset), dtype=np.uint64)
    batch, trace = KernelBackend().trace(world, spec, pset.params, rules, seeds)
    return PaperMeasure(
        legs=batch.laps.astype(float),
        contacts=batch.contact_steps.astype(float),
        power=np.asarray(batch.power, dtype=np.float64),
        mean_speed=trace[:, :, TRACE_V].mean(axis=1),
    )


@dataclass
class ShuttleResults:
    """What the shuttle-run experiments hand to the summary."""

    comparisons: list[Comparison]
    """NSGA2-LS against NSGA-II per formulation (Holm's family)."""
    paper_rows: list[tuple[str, str, str]]
    """(quantity, paper, ours) rows of the paper-vs-ours table."""
    abc: dict[str, int]
    """The deployable set's A, B, C (policy indices), for the switching run."""


def run_shuttle(
    doc: Document,
    budgets: Budgets,
    records: list[ExperimentRecord],
    advance: Callable[[int], None],
) -> ShuttleResults:
    """Items 3, 4, 6 and the shuttle-run part of 7."""
    rows: list[tuple[str, str, str]] = []
    course = load_world("shuttle-run")
    deployable, paper = shipped("shuttle-run.json"), shipped("shuttle-run-paper.json")
    with metered("shuttle-run fronts", records) as meter:
        abc, front_rows = _fronts(doc, course, paper, deployable)
        rows += front_rows
        meter.simulated_steps = (len(paper) + len(deployable)) * ShuttleRules().steps
        meter.seeds.append(0)
        meter.settings = {
            "sets": "shipped (loaded, not re-evolved)",
            "paper measure": "kernel, shuttle-run, 20,000 steps",
        }
    genomes = {k: deployable.params[i] for k, i in abc.items()}
    spec = deployable.spec
    if not isinstance(spec, RNNSpec):
        raise TypeError("the shipped set is an RNN set")
    with metered("shuttle-run speed distributions", records) as meter:
        rows += _speeds(doc, spec, genomes, budgets)
        meter.simulated_steps = 3 * budgets.speed_trials * budgets.speed_steps
        meter.seeds += [SPEED_SEED + i for i in range(budgets.speed_trials)]
        meter.settings = {
            "world": "shuttle-run-noisy",
            "trials": str(budgets.speed_trials),
            "steps": str(budgets.speed_steps),
        }
    with metered("transfer", records) as meter:
        _transfer(doc, spec, genomes, budgets)
        meter.simulated_steps = 2 * 3 * budgets.transfer_trials * budgets.transfer_steps
        meter.seeds += [TRANSFER_SEED + i for i in range(budgets.transfer_trials + 1)]
        meter.settings = {
            "trials": str(budgets.transfer_trials),
            "steps": str(budgets.transfer_steps),
        }
    comparisons: list[Comparison] = []
    with metered("shuttle-run NSGA2-LS vs NSGA-II", records) as meter:
        doc.heading("Shuttle-run: NSGA2-LS over evaluations, against NSGA-II, attainment")
        doc.text(
            f"{budgets.shuttle_seeds} seeds per formulation and algorithm, "
            f"{budgets.shuttle_evaluations:,} evaluation units each (a trial is one unit), "
            f"{budgets.shuttle_steps or 20_000}-step trials, population {budgets.population}; "
            "the same SBX/PM parameters and reference point for both; NSGA-II's front is "
            "its archive of everything it evaluated. The paper formulation runs with "
            "contacts as a constraint (as its shipped set was evolved); NSGA2-LS's greedy "
            f"local search is held at {LOCAL_SEARCH_SHARE:.0%} of the budget (as for the "
            "shipped deployable set)."
        )
        for name, options in FORMULATIONS.items():
            comparison, spent = _evolution(doc, name, options, budgets, meter.seeds, advance)
            comparisons.append(comparison)
            meter.evaluations += spent
        meter.settings = {
            "seeds": str(budgets.shuttle_seeds),
            "evaluations per run": str(budgets.shuttle_evaluations),
            "steps": str(budgets.shuttle_steps or 20_000),
        }
    return ShuttleResults(comparisons, rows, abc)


def _fronts(
    doc: Document, course: World, paper: ParetoSet, deployable: ParetoSet
) -> tuple[dict[str, int], list[tuple[str, str, str]]]:
    doc.heading("Shuttle-run: both fronts in the paper's measure (paper Fig. 7)")
    minutes = ShuttleRules().steps * course.control_period / 60
    pm, dm = paper_measure(paper, course), paper_measure(deployable, course)
    pp, dp = picks(paper), picks(deployable)
    fig, ax = subplots(figsize=(7.5, 5))
    ax.scatter(pm.legs, pm.power, marker="o", alpha=0.6, label="paper formulation (shipped)")
    ax.scatter(dm.legs, dm.power, marker="s", alpha=0.8, label="deployable (shipped), re-evaluated")
    for sets, measure, style in ((pp, pm, "k"), (dp, dm, "r")):
        for letter, (centre, around) in sets.items():
            ax.scatter(
                measure.legs[around],
                measure.power[around],
                s=90,
                facecolors="none",
                edgecolors=style,
            )
            ax.annotate(
                letter[0],
                (measure.legs[centre], measure.power[centre]),
                color=style,
                xytext=(5, -12),
                textcoords="offset points",
                fontsize=11,
                weight="bold",
            )
    ax.set_xlabel(f"legs in {ShuttleRules().steps:,} steps ({minutes:.1f} min)")
    ax.set_ylabel("power Σ 5|v| + 5|ω|")
    ax.set_title("shuttle-run fronts, one axis (circles: picks at ±0.1)")
    ax.legend(fontsize=8)
    doc.text(
        "Both shipped sets, every policy run once for 20,000 steps on the noise-free "
        "course in the paper's measure (legs, contacts, Σ 5|v| + 5|ω|). **Our course is "
        "not the paper's**: a lap here is one leg of 10.7 m, and full speed gives about "
        f"47 legs per trial against the paper's maximum of {PAPER_MAX_LAPS} laps; so "
        "compare legs per minute and mean path speed as well as counts. A, B, C are the "
        f"selector's picks at the targets {TARGETS} (stated before the run); the circles "
        f"are the picks with every target coordinate moved by ±{BAND}. Contacts must be "
        f"zero: paper set {int(pm.contacts.sum())} contact steps over all its policies, "
        f"deployable set {int(dm.contacts.sum())}."
    )
    doc.figure(fig, "shuttle_fronts", "Shuttle-run fronts in one measure (Fig. 7).")
    table = []
    for label, measure, sets in (("paper", pm, pp), ("deployable", dm, dp)):
        for letter, (centre, around) in sets.items():
            table.append(
                [
                    label,
                    letter,
                    str(centre),
                    ",".join(map(str, around)),
                    doc.number(measure.legs[centre], ".0f"),
                    doc.number(measure.legs[centre] / minutes, ".2f"),
                    doc.number(measure.mean_speed[centre], ".3f"),
                    doc.number(measure.power[centre], ".0f"),
                    doc.number(measure.contacts[centre], ".0f"),
                ]
            )
    doc.table(
        [
            "set",
            "pick",
            "policy",
            "picks at ±0.1",
            "legs",
            "legs/min",
            "mean path m/s",
            "power",
            "contacts",
        ],
        table,
    )
    best_paper = float(pm.legs.max())
    rows = [
        (
            "shuttle-run: most laps on the front",
            f"{PAPER_MAX_LAPS} laps / 15 min ({PAPER_MAX_LAPS / PAPER_TRIAL_MINUTES:.2f} per min)",
            f"{best_paper:.0f} legs / {minutes:.1f} min ({best_paper / minutes:.2f} per min)",
        ),
        (
            "shuttle-run: contacts on the fronts",
            "0 (policies that hit were disregarded)",
            f"{int(pm.contacts.sum())} paper set, {int(dm.contacts.sum())} deployable",
        ),
    ]
    return {k: v[0] for k, v in dp.items()}, rows


def _speeds(
    doc: Document, spec: RNNSpec, genomes: dict[str, FloatArray], b: Budgets
) -> list[tuple[str, str, str]]:
    doc.heading("Shuttle-run: speed distributions of A, B, C (paper Fig. 8)")
    world = load_world("shuttle-run-noisy")
    rules = dataclasses.replace(DEPLOYABLE, steps=b.speed_steps)
    seeds = np.array([SPEED_SEED + i for i in range(b.speed_trials)], dtype=np.uint64)
    letters = list(genomes)
    stacked = np.repeat(np.array([genomes[k] for k in letters]), len(seeds), axis=0)
    run = PymunkBackend().run_detailed(
        world, spec, stacked, rules, np.tile(seeds, len(letters)), record=True
    )
    rng = np.random.default_rng(SPEED_SEED)
    fig, (left, right) = subplots(1, 2, figsize=(10, 4))
    table, rows = [], []
    sim_minutes = b.speed_steps * world.control_period / 60
    for k, letter in enumerate(letters):
        trajs = run.trajectories[k * len(seeds) : (k + 1) * len(seeds)]
        v = np.concatenate([t.v[1::2] for t in trajs])  # 20 Hz samples -> 10 Hz
        w = np.abs(np.concatenate([t.omega[1::2] for t in trajs]))
        laps = run.batch.laps[k * len(seeds) : (k + 1) * len(seeds)]
        contacts = int(run.batch.contact_steps[k * len(seeds) : (k + 1) * len(seeds)].sum())
        med, lo, hi = median_ci(v, rng)
        wmed, wlo, whi = median_ci(w, rng)
        left.hist(v, bins=30, alpha=0.5, density=True, label=letter)
        right.hist(w, bins=30, alpha=0.5, density=True, label=letter)
        table.append(
            [
                letter,
                f"{doc.number(med, '.3f')} [{doc.number(lo, '.3f')}, {doc.number(hi, '.3f')}]",
                f"{PAPER_MEDIANS[letter]:.2f}",
                f"{doc.number(wmed, '.3f')} [{doc.number(wlo, '.3f')}, {doc.number(whi, '.3f')}]",
                doc.number(np.mean(laps), ".2f"),
                f"{PAPER_LAPS_3MIN[letter]:g}",
                str(contacts),
            ]
        )
        rows.append(
            (
                f"Fig. 8 median speed {letter}",
                f"{PAPER_MEDIANS[letter]:.2f} m/s (real robot)",
                f"{med:.3f} [{lo:.3f}, {hi:.3f}] m/s (pymunk)",
            )
        )
    left.set_xlabel("translational speed, m/s")
    right.set_xlabel("|turn rate|, rad/s")
    left.set_ylabel("density")
    left.legend()
    left.set_title(f"{b.speed_trials} trials × {sim_minutes:.1f} min, 10 Hz")
    doc.text(
        f"The deployable set's A, B, C in pymunk on the noisy course (sensor and odometry "
        f"noise, actuation gains in [0.8, 1.0], random starts within 0.25 m and 15°), "
        f"{b.speed_trials} trials of {sim_minutes:.1f} simulated minutes each, sampled at "
        "10 Hz. Medians with 95 % bootstrap CIs, beside the paper's medians, which were "
        "measured on the real robot (Art, a P3-AT) on a different course; laps here are "
        "legs of 10.7 m, the paper's laps are its own."
    )
    doc.table(
        [
            "policy",
            "median v m/s [CI]",
            "paper",
            "median |ω| rad/s [CI]",
            "legs / trial",
            "paper laps / 3 min",
            "contacts",
        ],
        table,
    )
    doc.figure(fig, "shuttle_speeds", "Speed distributions of A, B, C (Fig. 8).")
    return rows


def perturbed_course(world: World, rng: np.random.Generator) -> tuple[World, str]:
    """The shuttle-run "similar but not identical" (§4.3): each interior obstacle moved by
    at most :data:`MOVE_MAX`, the corridor's width scaled by a factor in
    1 ± :data:`CORRIDOR` (obstacles on the walls move with them), and the actuation gains
    lowered to :data:`LOWER_GAIN`. Returns the world and a description of the draw."""
    factor = float(rng.uniform(1 - CORRIDOR, 1 + CORRIDOR))
    ys = [o.center[1] for o in world.obstacles if isinstance(o, Box)]
    mid = (min(ys) + max(ys)) / 2
    moved: list[Obstacle] = []
    shifts: list[float] = []
    for o in world.obstacles:
        if not isinstance(o, Box):
            moved.append(o)
            continue
        x, y = o.center
        w, h = o.size
        wall = max(w, h) >= 3.0
        y = mid + (y - mid) * factor
        if wall:
            h = h * factor if h > w else h
        else:
            angle = rng.uniform(0, 2 * np.pi)
            r = MOVE_MAX * np.sqrt(rng.uniform())
            x, y = x + r * np.cos(angle), y + r * np.sin(angle)
            shifts.append(float(r))
        moved.append(dataclasses.replace(o, center=(float(x), float(y)), size=(float(w), float(h))))
    noise = dataclasses.replace(world.noise, actuation_gain=LOWER_GAIN)
    start = dataclasses.replace(world.start, y=mid + (world.start.y - mid) * factor)
    goal = (world.goal[0], mid + (world.goal[1] - mid) * factor)
    out = dataclasses.replace(
        world,
        name=f"{world.name}-perturbed",
        obstacles=tuple(moved),
        noise=noise,
        start=start,
        goal=goal,
    )
    moves = ", ".join(f"{s:.2f}" for s in shifts)
    what = (
        f"corridor width × {factor:.3f}, obstacles moved {moves} m, actuation gains in {LOWER_GAIN}"
    )
    return out, what


def _transfer(doc: Document, spec: RNNSpec, genomes: dict[str, FloatArray], b: Budgets) -> None:
    doc.heading("Transfer: courses evolution never saw (paper §4.3)")
    noisy = load_world("shuttle-run-noisy")
    rng = np.random.default_rng(TRANSFER_SEED)
    perturbed, what = perturbed_course(noisy, rng)
    other = dataclasses.replace(load_world(OTHER_WORLD), noise=noisy.noise)
    rules = dataclasses.replace(DEPLOYABLE, steps=b.transfer_steps)
    seeds = np.array([TRANSFER_SEED + 1 + i for i in range(b.transfer_trials)], dtype=np.uint64)
    letters = list(genomes)
    stacked = np.repeat(np.array([genomes[k] for k in letters]), len(seeds), axis=0)
    table = []
    minutes = b.transfer_steps * noisy.control_period / 60
    for world in (perturbed, other):
        run = PymunkBackend().run_detailed(
            world, spec, stacked, rules, np.tile(seeds, len(letters)), record=True
        )
        for k, letter in enumerate(letters):
            sl = slice(k * len(seeds), (k + 1) * len(seeds))
            v = np.concatenate([t.v[1:] for t in run.trajectories[sl]])
            laps = run.batch.laps[sl]
            spread = f"{doc.number(laps.min(), '.0f')}–{doc.number(laps.max(), '.0f')}"
            table.append(
                [
                    world.name,
                    letter,
                    f"{doc.number(np.median(laps), '.1f')} ({spread})",
                    str(int((run.batch.contact_steps[sl] > 0).sum())),
                    str(int(run.batch.contact_steps[sl].sum())),
                    doc.number(np.median(v), ".3f"),
                ]
            )
    doc.text(
        f"The deployable set's A, B, C, {b.transfer_trials} noisy trials of {minutes:.1f} "
        f"simulated minutes each in pymunk, on (1) the shuttle-run perturbed ({what}; drawn "
        f"with seed {TRANSFER_SEED}), and (2) the shipped world `{OTHER_WORLD}` with the "
        "noisy course's noise model; a lap there is one run between its S and G."
    )
    doc.table(
        [
            "course",
            "policy",
            "laps median (min–max)",
            "trials with contact",
            "contact steps",
            "median v m/s",
        ],
        table,
    )


def _evolution(
    doc: Document,
    name: str,
    options: dict[str, object],
    b: Budgets,
    seeds_used: list[int],
    advance: Callable[[int], None],
) -> tuple[Comparison, int]:
    """One formulation's runs of both algorithms, figures and table; the comparison and
    the evaluation units spent."""
    registry = default_registry()
    problem, reference = registry.build(
        name,
        ProblemOptions(steps=b.shuttle_steps, **options),  # type: ignore[arg-type]
    )
    per_row = (
        max(1, getattr(problem, "scenarios", 0)) if isinstance(problem, ShuttleRunProblem) else 1
    )
    doc.heading(name, level=3)
    initial = shipped(SHIPPED[name]).params[: b.population // 2] if b.seed_shuttle_runs else None
    if initial is not None:
        doc.text(
            f"*Quick only:* both algorithms' initial populations hold the first "
            f"{len(initial)} policies of the shipped set `{SHIPPED[name]}` (the rest "
            "uniform), so that a feasible front exists at this budget."
        )
    ours, theirs = [], []
    for seed in range(b.shuttle_seeds):
        config = RunConfig(
            problem=name,
            seed=seed,
            evaluations=b.shuttle_evaluations,
            population=b.population,
            workers=b.workers,
            steps=b.shuttle_steps,
            local_search="greedy",
            local_search_share=LOCAL_SEARCH_SHARE,
            **options,  # type: ignore[arg-type]
        )
        ours.append(run_nsga2ls(problem, config, reference, b.workers, initial))
        advance(ours[-1].evaluations)
        theirs.append(run_nsga2(problem, config, reference, per_row, initial))
        advance(theirs[-1].evaluations)
        seeds_used.append(seed)
    columns = [0, 2] if len(problem.objectives) == 3 else [0, 1]

    def front2(run: RunOutcome) -> FloatArray:
        return nondominated(run.front[:, columns]) if len(run.front) else np.zeros((0, 2))

    fig = plot_curves(
        {"NSGA2-LS": ours, "NSGA-II": theirs}, f"{name}: hypervolume over evaluations"
    )
    doc.figure(fig, f"{name}_hypervolume", f"{name}: hypervolume over evaluations.")
    fig = plot_shares(ours, f"{name}: NSGA2-LS operator budget shares")
    doc.figure(fig, f"{name}_shares", f"{name}: operator shares over evaluations (median).")
    ours2 = [f for f in map(front2, ours) if len(f)]
    theirs2 = [f for f in map(front2, theirs) if len(f)]
    if ours2 and theirs2:
        # best (attained by one run), median, worst (attained by every run)
        pct = sorted({100.0 / min(len(ours2), len(theirs2)), 50.0, 100.0})
        surfaces = {"NSGA2-LS": attainment(ours2, pct), "NSGA-II": attainment(theirs2, pct)}
        diff = attainment_difference(ours2, theirs2)
        fig = plot_eaf(
            surfaces,
            _bounded(diff, np.vstack(ours2 + theirs2)),
            ("NSGA2-LS", "NSGA-II"),
            f"{name}: attainment (best, median, worst)",
        )
        doc.figure(
            fig, f"{name}_eaf", f"{name}: empirical attainment surfaces and their difference."
        )
    else:
        doc.text("**No EAF:** a run found no feasible policy.")
    rows = []
    for algo, runs in (("NSGA2-LS", ours), ("NSGA-II", theirs)):
        m, i = median_iqr([r.hypervolume for r in runs])
        rows.append(
            [
                algo,
                str(len(runs)),
                f"{doc.number(m, '.6g')} ({doc.number(i, '.3g')})",
                doc.number(np.median([len(r.front) for r in runs]), ".0f"),
                doc.number(np.median([r.evaluations for r in runs]), ".0f"),
            ]
        )
    doc.table(["algorithm", "runs", "hypervolume median (IQR)", "front size", "evaluations"], rows)
    spent = sum(r.evaluations for r in (*ours, *theirs))
    return (
        compare(
            f"{name}: hypervolume",
            [r.hypervolume for r in ours],
            [r.hypervolume for r in theirs],
        ),
        spent,
    )


def _bounded(diff: FloatArray, points: FloatArray) -> FloatArray:
    """The difference's rectangles with infinite corners cut at the data's bounding box."""
    if len(diff) == 0:
        return diff
    lo, hi = points.min(axis=0), points.max(axis=0)
    pad = np.where(hi - lo > 0, 0.1 * (hi - lo), 1.0)
    out = diff.copy()
    for col, axis in ((0, 0), (1, 1), (2, 0), (3, 1)):
        out[:, col] = np.clip(out[:, col], lo[axis] - pad[axis], hi[axis] + pad[axis])
    return out
