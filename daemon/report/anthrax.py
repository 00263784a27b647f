"""The anthrax experiments (paper §3, Figs. 3 and 4) and their statistics (issue #15 1, 2, 7).

- **Fronts** (Fig. 3): independent NSGA2-LS runs per FSC size (2, 3, 4 nodes), merged
  into one non-dominated set. Each member's *long-run action shares* — the share of
  days on which it declares, reviews, studies or waits, averaged over the (node, state)
  chain from b0 over 5000 days — label the pieces of the front, and find the trivial
  extremes by their behaviour: the member that declares (nearly) every day, and the one
  that never declares and never investigates.
- **Seven policies** (Fig. 4): chosen by the rule :data:`FIG4_TARGETS` states, each
  simulated over the paper's 5000 days × 50 repetitions (undiscounted), beside its
  exact discounted value (γ = 0.99, what evolution optimised); the linear trade-off of
  the false-alarm ratio against lives lost, with a bootstrap CI of its slope.
- **Statistics**: hypervolume and operator shares over evaluations; NSGA2-LS against
  pymoo's NSGA-II at equal evaluations (hypervolume and additive ε).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ...policies.arrays import FloatArray
from ...policies.evolve.config import RunConfig
from ...policies.evolve.fsc_problem import FSCProblem
from ...policies.evolve.registry import ProblemOptions
from ...policies.fsc import START_NODE, FSCEvaluator, batch_probabilities, simulate
from ...policies.fsc_deterministic import deterministic_values
from ...policies.mrpomdp.model import MRPOMDP
from ...policies.objectives import Objective
from ..problems import default_registry
from .budget import Budgets
from .document import Document, subplots
from .figures import plot_curves, plot_shares
from .record import ExperimentRecord, metered
from .runs import RunOutcome, run_nsga2, run_nsga2ls
from .stats import (
    Comparison,
    compare,
    epsilon_additive,
    median_iqr,
    nondominated,
    slope_ci,
)

#: Fig. 4's selection rule, stated before the run: the front member nearest to each of
#: these targets on loss of life normalised over the merged front (0 = fewest deaths),
#: seven targets spread over the middle [0.2, 0.8]; a member is picked at most once.
FIG4_TARGETS = tuple(np.round(np.linspace(0.2, 0.8, 7), 3))
#: Days over which the long-run action shares are averaged.
SHARE_DAYS = 5000
#: An action counts as used by a policy from this long-run share on (names a piece).
USED_SHARE = 0.05
#: The paper's Fig. 4 slope: about +1.5 in the false-alarm ratio per 1000 lives saved.
PAPER_SLOPE_PER_1000 = -1.5
#: Seed of the Monte-Carlo simulation and of the bootstrap generators.
SIM_SEED = 15_000


@dataclass(frozen=True, eq=False)
class Member:
    """One policy of the merged anthrax front."""

    nodes: int
    """FSC size it was evolved with."""
    genome: FloatArray
    """Its logits."""
    values: FloatArray
    """(3,) exact discounted values: loss of life, false alarms, man-hours."""
    shares: FloatArray
    """(4,) long-run action shares: declare, review, study, wait."""


def action_shares(model: MRPOMDP, problem: FSCProblem, genome: FloatArray) -> FloatArray:
    """Share of each action over ``SHARE_DAYS`` days from b0, averaged exactly over the
    (node, state) chain (the Cesàro mean, robust to periodic chains)."""
    shares: FloatArray = batch_action_shares(model, problem, np.asarray(genome)[None])[0]
    return shares


def batch_action_shares(model: MRPOMDP, problem: FSCProblem, genomes: FloatArray) -> FloatArray:
    """:func:`action_shares` of (B, n) genomes at once: (B, A)."""
    psi, eta = batch_probabilities(problem.spec, genomes)
    b, n_nodes, n_s = psi.shape[0], psi.shape[1], model.n_states
    # joint[b, n, s, n', s'] = sum_a psi[n,a] T[a,s,s'] sum_z O[a,s',z] eta[n,z,n']
    joint = np.einsum(
        "bna,ast,atz,bnzm->bnsmt", psi, model.transitions, model.observation_probs, eta
    )
    chain = joint.reshape(b, n_nodes * n_s, n_nodes * n_s)
    dist = np.zeros((b, n_nodes * n_s))
    dist[:, START_NODE * n_s : START_NODE * n_s + n_s] = model.start
    mean = np.zeros_like(dist)
    for _ in range(SHARE_DAYS):
        mean += dist
        dist = np.einsum("bi,bij->bj", dist, chain)
    node_weight = (mean / SHARE_DAYS).reshape(b, n_nodes, n_s).sum(axis=2)
    shares: FloatArray = np.einsum("bn,bna->ba", node_weight, psi)
    return shares


def with_outbreak_count(model: MRPOMDP) -> MRPOMDP:
    """The model with a fourth "objective" counting outbreaks (normal → D1 transitions),
    for the false-alarm *ratio* of Fig. 4; the other rewards are unchanged."""
    normal, day1 = model.index("state", "normal"), model.index("state", "D1")
    extra = np.zeros((1, *model.rewards.shape[1:]))
    extra[0, :, normal, day1] = 1.0
    return dataclasses.replace(
        model,
        objectives=(*model.objectives, Objective("outbreaks", "min", "outbreaks", "")),
        rewards=np.concatenate([model.rewards, extra]),
    )


def piece_label(model: MRPOMDP, shares: FloatArray) -> str:
    """A piece's name: the actions a policy uses (share ≥ :data:`USED_SHARE`)."""
    used = [a for a, s in zip(model.actions, shares, strict=True) if s >= USED_SHARE]
    return " + ".join(used) if used else "none"


@dataclass
class AnthraxResults:
    """What the anthrax experiments hand to the summary tables."""

    comparisons: list[Comparison]
    """NSGA2-LS against NSGA-II (for Holm's family)."""
    paper_rows: list[tuple[str, str, str]]
    """(quantity, paper, ours) rows of the paper-vs-ours table."""


def run_anthrax(
    doc: Document,
    budgets: Budgets,
    records: list[ExperimentRecord],
    advance: Callable[[int], None],
) -> AnthraxResults:
    """Items 1, 2 and anthrax's part of 7: sections, figures and records."""
    registry = default_registry()
    outcomes: dict[int, list[RunOutcome]] = {}
    problems: dict[int, FSCProblem] = {}
    reference = np.zeros(3)
    doc.heading("Anthrax: the approximate Pareto policy set (paper Fig. 3)")
    with metered("anthrax fronts", records) as meter:
        for nodes in budgets.anthrax_nodes:
            problem, reference = registry.build("anthrax", ProblemOptions(nodes=nodes))
            if not isinstance(problem, FSCProblem):
                raise TypeError("the anthrax problem is an FSC problem")
            problems[nodes] = problem
            outcomes[nodes] = []
            for seed in range(budgets.anthrax_seeds):
                config = _config(budgets, nodes, seed, budgets.anthrax_evaluations)
                outcome = run_nsga2ls(problem, config, reference, workers=0)
                outcomes[nodes].append(outcome)
                meter.evaluations += outcome.evaluations
                meter.seeds.append(seed)
                advance(outcome.evaluations)
        meter.settings = {
            "nodes": ",".join(map(str, budgets.anthrax_nodes)),
            "runs per size": str(budgets.anthrax_seeds),
            "evaluations per run": str(budgets.anthrax_evaluations),
            "population": str(budgets.population),
            "local search": "conjugate gradient (auto)",
        }
        model = problems[budgets.anthrax_nodes[0]].model
        members = _merge(model, problems, outcomes)
        _front_section(doc, model, members, budgets)
    with metered("anthrax seven policies", records) as meter:
        rows = _seven_policies(doc, model, problems, members, budgets)
        meter.simulated_steps = 7 * budgets.fig4_days * budgets.fig4_repetitions
        meter.seeds.append(SIM_SEED)
        meter.settings = {
            "days": str(budgets.fig4_days),
            "repetitions": str(budgets.fig4_repetitions),
            "rule": f"nearest to {[float(t) for t in FIG4_TARGETS]} on normalised loss of life",
        }
    with metered("anthrax NSGA2-LS vs NSGA-II", records) as meter:
        nodes = budgets.anthrax_compare_nodes
        problem = problems[nodes]
        theirs = []
        for seed in range(budgets.anthrax_seeds):
            config = _config(budgets, nodes, seed, budgets.anthrax_evaluations)
            outcome = run_nsga2(problem, config, reference)
            theirs.append(outcome)
            meter.evaluations += outcome.evaluations
            meter.seeds.append(seed)
            advance(outcome.evaluations)
        meter.settings = {"nodes": str(nodes), "evaluations per run": str(config.evaluations)}
        comparisons = _statistics(doc, outcomes, theirs, nodes, reference)
    return AnthraxResults(comparisons, rows)


def _config(budgets: Budgets, nodes: int, seed: int, evaluations: int) -> RunConfig:
    return RunConfig(
        problem="anthrax",
        nodes=nodes,
        seed=seed,
        evaluations=evaluations,
        population=budgets.population,
        workers=0,  # inline: a worker pool's overhead outweighs an FSC evaluation's cost
    )


def _merge(
    model: MRPOMDP, problems: dict[int, FSCProblem], outcomes: dict[int, list[RunOutcome]]
) -> list[Member]:
    """The non-dominated members of every run of every size."""
    pool = [
        (nodes, x, f)
        for nodes, runs in outcomes.items()
        for run in runs
        for x, f in zip(run.genomes, run.front, strict=True)
    ]
    f_all = np.array([f for _, _, f in pool])
    front = nondominated(f_all)
    on_front = {tuple(row) for row in front}
    kept: list[tuple[int, FloatArray, FloatArray]] = []
    seen: set[tuple[float, ...]] = set()
    for nodes, x, f in pool:
        key = tuple(f)
        if key in seen or key not in on_front:
            continue
        seen.add(key)
        kept.append((nodes, x, f))
    members = []
    for nodes, problem in problems.items():
        rows = [(x, f) for n, x, f in kept if n == nodes]
        if not rows:
            continue
        genomes = np.array([x for x, _ in rows])
        shares = batch_action_shares(model, problem, genomes)
        members += [Member(nodes, x, f, s) for (x, f), s in zip(rows, shares, strict=True)]
    return sorted(members, key=lambda m: float(m.values[0]))


def _front_section(doc: Document, model: MRPOMDP, members: list[Member], b: Budgets) -> None:
    declare, wait = model.actions.index("declare"), model.actions.index("wait")
    f = np.array([m.values for m in members])
    shares = np.array([m.shares for m in members])
    labels = [piece_label(model, m.shares) for m in members]
    always = int(np.argmax(shares[:, declare]))
    idle = shares[:, declare] + shares[:, [i for i in range(4) if i not in (declare, wait)]].sum(1)
    never = int(np.argmin(idle - 1e-9 * f[:, 0]))
    constant = deterministic_values(model, 1)
    doc.text(
        f"{len(members)} non-dominated policies merged from {b.anthrax_seeds} independent "
        f"NSGA2-LS runs for each FSC size {', '.join(map(str, b.anthrax_nodes))} "
        f"({b.anthrax_evaluations:,} evaluations each). The figure is a *projection* of a "
        "3-objective front: loss of life against false alarms, man-hours as the marker's "
        "area; the colours are the pieces of the front, named by the actions a policy "
        f"uses in the long run (share ≥ {USED_SHARE:.0%} of {SHARE_DAYS} days from b0). "
        "Values are the exact discounted expectations (γ = 0.99) the runs optimised."
    )
    fig, ax = subplots(figsize=(7.5, 5))
    area = 15 + 185 * (f[:, 2] - f[:, 2].min()) / max(np.ptp(f[:, 2]), 1e-12)
    for label in dict.fromkeys(labels):
        sel = np.array([lab == label for lab in labels])
        ax.scatter(f[sel, 0], f[sel, 1], s=area[sel], alpha=0.6, label=label)
    for idx, name in ((always, "always declare"), (never, "never declare")):
        ax.annotate(name, (f[idx, 0], f[idx, 1]), xytext=(8, 8), textcoords="offset points")
    ax.set_xlabel("loss of life (expected deaths, discounted)")
    ax.set_ylabel("false alarms (expected, discounted)")
    ax.set_title("anthrax: projection of the 3-objective front (area: man-hours)")
    ax.legend(title="piece (actions used)", fontsize=8)
    doc.figure(fig, "anthrax_front", "Anthrax front, merged over runs and FSC sizes (Fig. 3).")
    rows = []
    for label in dict.fromkeys(labels):
        sel = np.array([lab == label for lab in labels])
        mean = shares[sel].mean(axis=0)
        rows.append(
            [
                label,
                str(int(sel.sum())),
                *(doc.number(100 * s, ".1f", f"{label} share") + " %" for s in mean),
                f"{doc.number(f[sel, 0].min())}–{doc.number(f[sel, 0].max())}",
                f"{doc.number(f[sel, 1].min())}–{doc.number(f[sel, 1].max())}",
            ]
        )
    doc.table(
        ["piece", "policies", *(f"{a} share" for a in model.actions), "loss of life", "alarms"],
        rows,
    )
    found = []
    for idx, name, const in ((always, "always declare", declare), (never, "never declare", wait)):
        found.append(
            [
                name,
                f"{doc.number(100 * shares[idx, declare], '.1f')} % declare, "
                f"{doc.number(100 * shares[idx, wait], '.1f')} % wait",
                ", ".join(doc.number(v) for v in f[idx]),
                ", ".join(doc.number(v) for v in constant[const]),
            ]
        )
    doc.text(
        "The trivial extremes, found by behaviour (the member with the largest declare "
        "share; the member that least declares or investigates), beside the exact value "
        "of the constant one-node controller they should approach:"
    )
    doc.table(["extreme", "long-run shares", "values (life, alarms, hours)", "constant"], found)


def _seven_policies(
    doc: Document,
    model: MRPOMDP,
    problems: dict[int, FSCProblem],
    members: list[Member],
    b: Budgets,
) -> list[tuple[str, str, str]]:
    doc.heading("Anthrax: seven policies over 5000 days (paper Fig. 4)")
    f = np.array([m.values for m in members])
    span = max(float(np.ptp(f[:, 0])), 1e-12)
    norm = (f[:, 0] - f[:, 0].min()) / span
    picked: list[int] = []
    for target in FIG4_TARGETS:
        order = np.argsort(np.abs(norm - target), kind="stable")
        pick = next((int(i) for i in order if int(i) not in picked), int(order[0]))
        picked.append(pick)
    counted = with_outbreak_count(model)
    rng = np.random.default_rng(SIM_SEED)
    lives, ratios, rows, hours_list = [], [], [], []
    undiscounted = []
    for k, i in enumerate(picked):
        m = members[i]
        spec = problems[m.nodes].spec
        totals = simulate(counted, spec, m.genome, b.fig4_days, b.fig4_repetitions, rng)
        ratio = totals[:, 1] / np.maximum(totals[:, 3], 1.0)
        hours_list.append(float(totals[:, 2].mean()))
        lives.append(totals[:, 0] / 1000.0)
        ratios.append(ratio)
        exact = FSCEvaluator(model, spec).expected_totals(m.genome, b.fig4_days)
        undiscounted.append(exact)
        rows.append(
            [
                str(k + 1),
                f"{m.nodes}",
                doc.number(FIG4_TARGETS[k], ".2f"),
                ", ".join(doc.number(v) for v in m.values),
                f"{doc.number(totals[:, 0].mean())} ± {doc.number(totals[:, 0].std(ddof=1))}",
                f"{doc.number(totals[:, 1].mean())} ± {doc.number(totals[:, 1].std(ddof=1))}",
                f"{doc.number(ratio.mean())} ± {doc.number(ratio.std(ddof=1))}",
                f"{doc.number(totals[:, 2].mean())}",
                ", ".join(doc.number(v) for v in exact),
            ]
        )
    slope, intercept, low, high = slope_ci(lives, ratios, np.random.default_rng(SIM_SEED + 1))
    disc = np.array([members[i].values for i in picked])
    und = np.array(undiscounted)
    flags = []
    for j, name in enumerate(model.objective_names):
        if not np.array_equal(
            np.argsort(disc[:, j], kind="stable"), np.argsort(und[:, j], kind="stable")
        ):
            flags.append(name)
    doc.text(
        f"Rule (stated before the run): the member nearest to each normalised loss of life "
        f"{', '.join(f'{t:g}' for t in FIG4_TARGETS)} (0 = fewest deaths on the merged "
        f"front), each picked once. Each simulated {b.fig4_days} days × "
        f"{b.fig4_repetitions} repetitions (undiscounted; mean ± sd); the false-alarm "
        "ratio is false alarms over outbreaks per repetition. Beside it the exact "
        "discounted value (γ = 0.99) the runs optimised, and the exact undiscounted "
        f"{b.fig4_days}-day expectation."
    )
    doc.table(
        [
            "#",
            "nodes",
            "target",
            "discounted (life, alarms, hours)",
            "lives lost",
            "false alarms",
            "FA ratio",
            "man-hours",
            f"exact {b.fig4_days}-day (life, alarms, hours)",
        ],
        rows,
    )
    doc.text(
        f"Fitted line: FA ratio = {doc.number(slope)} × (lives lost / 1000) + "
        f"{doc.number(intercept)}; slope 95 % bootstrap CI [{doc.number(low)}, "
        f"{doc.number(high)}] (resampling each policy's repetitions). The paper: about "
        f"{-PAPER_SLOPE_PER_1000:g} more in the ratio per 1000 lives saved, i.e. a slope of "
        f"about {PAPER_SLOPE_PER_1000:g}. "
        + (
            f"**Reordering:** the discounted and the undiscounted {b.fig4_days}-day values "
            f"order the seven policies differently on {', '.join(flags)}."
            if flags
            else f"The discounted and undiscounted {b.fig4_days}-day values order the seven "
            "policies the same way on every objective."
        )
    )
    fig, ax = subplots(figsize=(7, 4.5))
    mx = np.array([v.mean() for v in lives])
    hours = np.array(hours_list)
    my = np.array([v.mean() for v in ratios])
    ax.errorbar(
        mx,
        my,
        xerr=[v.std(ddof=1) for v in lives],
        yerr=[v.std(ddof=1) for v in ratios],
        fmt="none",
        ecolor="grey",
    )
    ax.scatter(mx, my, s=20 + 180 * (hours - hours.min()) / max(np.ptp(hours), 1e-12), alpha=0.7)
    xs = np.linspace(mx.min(), mx.max(), 10)
    ax.plot(xs, slope * xs + intercept, "--", label=f"fit: slope {slope:.3g} per 1000 lives")
    ax.set_xlabel("lives lost (thousands)")
    ax.set_ylabel("false alarms / outbreaks")
    ax.set_title(f"seven policies, {b.fig4_days} days × {b.fig4_repetitions} (sd bars)")
    ax.legend()
    doc.figure(fig, "anthrax_seven", "Seven policies simulated (Fig. 4); area: man-hours.")
    return [
        (
            "anthrax Fig. 4 slope (FA ratio per 1000 lives)",
            f"≈ {PAPER_SLOPE_PER_1000:g}",
            f"{slope:.3g} [{low:.3g}, {high:.3g}]",
        )
    ]


def _statistics(
    doc: Document,
    ours: dict[int, list[RunOutcome]],
    theirs: list[RunOutcome],
    nodes: int,
    reference: FloatArray,
) -> list[Comparison]:
    doc.heading("Anthrax: NSGA2-LS over evaluations, and against NSGA-II")
    fig = plot_curves(
        {f"NSGA2-LS {k} nodes": runs for k, runs in ours.items()}
        | {f"NSGA-II {nodes} nodes": theirs},
        "anthrax: archive hypervolume over evaluations (median, IQR band)",
    )
    doc.figure(fig, "anthrax_hypervolume", "Anthrax hypervolume over evaluations.")
    fig = plot_shares(ours[nodes], f"anthrax {nodes} nodes: NSGA2-LS operator budget shares")
    doc.figure(fig, "anthrax_shares", "Anthrax operator shares over evaluations (median).")
    mine = ours[nodes]
    ideal = np.min(np.vstack([r.front for r in [*mine, *theirs] if len(r.front)]), axis=0)
    scale = np.where(reference - ideal > 0, reference - ideal, 1.0)
    union = nondominated(np.vstack([r.front for r in [*mine, *theirs] if len(r.front)]))
    ref_set = (union - ideal) / scale

    def eps(run: RunOutcome) -> float:
        return epsilon_additive((run.front - ideal) / scale, ref_set) if len(run.front) else 1.0

    hv = compare(
        f"anthrax {nodes} nodes: hypervolume",
        [r.hypervolume for r in mine],
        [r.hypervolume for r in theirs],
    )
    # ε: smaller is better; compare its negative so that A12 > 0.5 favours NSGA2-LS too.
    ep = compare(
        f"anthrax {nodes} nodes: −(additive ε)",
        [-eps(r) for r in mine],
        [-eps(r) for r in theirs],
    )
    rows = []
    for algo, runs in (("NSGA2-LS", mine), ("NSGA-II", theirs)):
        hv_m, hv_i = median_iqr([r.hypervolume for r in runs])
        ep_m, ep_i = median_iqr([eps(r) for r in runs])
        rows.append(
            [
                algo,
                str(len(runs)),
                f"{doc.number(hv_m, '.6g')} ({doc.number(hv_i, '.3g')})",
                f"{doc.number(ep_m, '.4g')} ({doc.number(ep_i, '.3g')})",
                doc.number(np.median([r.evaluations for r in runs]), ".0f"),
            ]
        )
    doc.text(
        f"{nodes}-node FSCs, the same seeds, population, SBX/PM parameters, budget and "
        "reference point (the registry's). NSGA-II's front is its archive of every "
        "solution it evaluated (a pymoo callback). The additive ε is measured on "
        "objectives normalised by the ideal point and the reference point, against the "
        "union of both algorithms' fronts. Median (IQR):"
    )
    doc.table(["algorithm", "runs", "hypervolume", "additive ε", "evaluations"], rows)
    return [hv, ep]
