"""``paretochair evolve``: evolve a Pareto set with NSGA2-LS (library: policies/evolve)."""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from ...policies.evolve.config import RunConfig, load_run_config
from ...policies.evolve.output import Archive, code_version, out_of_sample_set
from ...policies.evolve.registry import ProblemOptions
from ...policies.evolve.session import SessionPaths, run_session
from ...policies.paretoset import Provenance
from ...policies.setfile import read_set, write_set
from ..errors import ConfigError
from ..problems import default_registry
from ..progress import ProgressBar
from . import help_of


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``evolve`` sub-command."""
    registry = default_registry()
    listing = "; ".join(f"{e.name}: {e.summary}" for e in registry)
    parser = sub.add_parser(
        "evolve",
        help=help_of("evolve"),
        description=f"Evolve a Pareto set with NSGA2-LS. Problems: {listing}.",
    )
    parser.add_argument("problem", metavar="PROBLEM", help="problem name")
    parser.add_argument("--world", metavar="W", help="world file (simulated problems)")
    parser.add_argument("--model", metavar="M.yaml", help="MR-POMDP model file (FSC problems)")
    parser.add_argument("--nodes", type=int, metavar="N", help="FSC size (FSC problems)")
    parser.add_argument(
        "--steps", type=int, metavar="N", help="trial length in control steps (simulated problems)"
    )
    parser.add_argument(
        "--contacts-constraint",
        action="store_const",
        const=True,
        default=None,
        help="shuttle-run: any contact makes a policy infeasible",
    )
    parser.add_argument(
        "--max-policies", type=int, metavar="N", help="thin the written set to N policies"
    )
    parser.add_argument(
        "--no-crosscheck",
        action="store_const",
        const=False,
        default=None,
        dest="crosscheck",
        help="skip re-evaluating the final set in the problem's independent evaluator",
    )
    parser.add_argument("--config", metavar="RUN.yaml", help="run configuration file")
    budget = parser.add_mutually_exclusive_group()
    budget.add_argument("--evaluations", type=int, metavar="N", help="evaluation budget")
    budget.add_argument("--time", type=float, metavar="SECONDS", help="time budget")
    budget.add_argument(
        "--stagnation", type=int, metavar="K", help="stop after K children without progress"
    )
    parser.add_argument("--seed", type=int, metavar="S", help="run seed (required)")
    parser.add_argument("-o", "--output", metavar="SET", help="Pareto set file to write")
    parser.add_argument("--population", type=int, metavar="P", help="population size")
    parser.add_argument("--runs", type=int, metavar="R", help="independent runs to merge")
    parser.add_argument("--window", type=int, metavar="W", help="look-ahead window")
    parser.add_argument("--batch", type=int, metavar="B", help="children per evaluation task")
    parser.add_argument(
        "--local-search", choices=("auto", "cg", "greedy", "off"), help="local search operator"
    )
    parser.add_argument(
        "--local-search-share",
        type=float,
        metavar="F",
        help="hold the local search at this share of the evaluation budget (default: adapt)",
    )
    parser.add_argument(
        "--epsilon-scale",
        type=float,
        metavar="F",
        help="final set: ε = F x the problem's resolution (0: the exact archive)",
    )
    parser.add_argument(
        "--reinjection",
        type=int,
        metavar="K",
        help="re-inject the archive member the population lost every K children (0: never)",
    )
    parser.add_argument("--init", metavar="SET", help="Pareto set seeding the population")
    parser.add_argument("--checkpoint", metavar="DIR", help="write checkpoints to DIR")
    parser.add_argument("--resume", metavar="DIR", help="resume from the checkpoints in DIR")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="K", help="local worker processes (0: none)")
    where.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="Dask scheduler")
    parser.add_argument("--export", metavar="DIR", help="write the archive as CSV and npz")
    parser.add_argument("--history", metavar="PATH", help="history file (default: next to -o)")
    parser.add_argument(
        "--reevaluations", type=int, metavar="N", help="re-evaluation trials per final policy"
    )
    parser.add_argument(
        "--crosscheck-trials",
        type=int,
        metavar="N",
        help="problems on fixed scenarios: shared scenarios per policy in each cross-check",
    )
    parser.add_argument(
        "--deployed-steps", type=int, metavar="N", help="trial length of the as-deployed check"
    )
    parser.add_argument(
        "--rebuild",
        metavar="SET",
        help="instead of evolving: rebuild the set an earlier run wrote with this build's "
        "re-evaluation and cross-checks (its archive from --export DIR when given, else its "
        "own policies), write it to -o",
    )
    parser.add_argument(
        "--check",
        metavar="SET",
        help="instead of evolving: run the release checks of a shuttle-run-deployable set "
        "(keeps driving, kernel vs pymunk, speeds span) and exit 1 if one fails",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    """Parse the configuration, run the session, print where the results went."""
    if args.check:
        return release_check(args.problem, Path(args.check))
    if args.rebuild:
        return rebuild(args)
    config = load_run_config(args.config) if args.config else RunConfig()
    if config.problem and config.problem != args.problem:
        raise ConfigError(
            f"{args.config}: problem {config.problem!r} differs from the command line's "
            f"{args.problem!r}"
        )
    config = config.with_overrides(
        {
            "problem": args.problem,
            "world": args.world,
            "model": args.model,
            "nodes": args.nodes,
            "steps": args.steps,
            "contacts_as_constraint": args.contacts_constraint,
            "max_policies": args.max_policies,
            "crosscheck": args.crosscheck,
            "evaluations": args.evaluations,
            "time": args.time,
            "stagnation": args.stagnation,
            "seed": args.seed,
            "population": args.population,
            "runs": args.runs,
            "window": args.window,
            "batch": args.batch,
            "local_search": args.local_search,
            "local_search_share": args.local_search_share,
            "epsilon_scale": args.epsilon_scale,
            "reinjection": args.reinjection,
            "init": args.init,
            "workers": args.workers,
            "scheduler": args.scheduler,
            "reevaluations": args.reevaluations,
            "crosscheck_trials": args.crosscheck_trials,
            "deployed_steps": args.deployed_steps,
        }
    )
    if args.checkpoint and args.resume and Path(args.checkpoint) != Path(args.resume):
        raise ConfigError("--checkpoint and --resume name different directories")
    checkpoint = args.resume or args.checkpoint
    paths = SessionPaths(
        output=Path(args.output) if args.output else None,
        export=Path(args.export) if args.export else None,
        history=Path(args.history) if args.history else None,
        checkpoint=Path(checkpoint) if checkpoint else None,
        resume=args.resume is not None,
    )
    total = config.evaluations * config.runs if config.evaluations else None
    with ProgressBar(total=total, file=sys.stderr, disable=args.no_progress) as bar:
        session = run_session(config, default_registry(), paths, progress=bar)
    result = session.result
    print(
        f"{result.problem}: {result.genomes.shape[0]} non-dominated solutions, "
        f"hypervolume {result.hypervolume:.6g}, {result.evaluations} evaluations"
    )
    for path in session.written:
        print(f"  wrote {path}")
    return 0


def rebuild(args: argparse.Namespace) -> int:
    """``--rebuild SET``: the set an earlier run wrote, re-evaluated and cross-checked anew.

    For a problem on fixed scenarios (its registry entry has ``fresh_scenarios``): out of
    sample over ``--reevaluations`` fresh scenarios, the raw and as-deployed cross-checks
    on shared ones (:func:`~paretochair.policies.evolve.output.out_of_sample_set`). The
    run's provenance is kept and what is new is added to it.
    """
    registry = default_registry()
    entry = registry.get(args.problem)
    old = read_set(args.rebuild)
    if old.provenance.problem != args.problem:
        raise ConfigError(
            f"{args.rebuild}: a set of {old.provenance.problem!r}, not {args.problem!r}"
        )
    if entry.fresh_scenarios is None or not args.output:
        raise ConfigError("--rebuild needs -o and a problem evaluated on fixed scenarios")
    run_doc = dict(old.provenance.config.get("run", {}))
    config = RunConfig.model_validate(run_doc).with_overrides(
        {
            "reevaluations": args.reevaluations,
            "max_policies": args.max_policies,
            "seed": args.seed,
            "crosscheck_trials": args.crosscheck_trials,
            "deployed_steps": args.deployed_steps,
        }
    )
    options = ProblemOptions(world=args.world, steps=args.steps)
    problem, reference = registry.build(args.problem, options)
    if args.export:
        with np.load(Path(args.export) / "archive.npz") as npz:
            archive = Archive(npz["X"], npz["F"], npz["G"], npz["reference_point"])
    else:
        archive = Archive(old.params, old.values, old.violations, reference)
    fresh = entry.fresh_scenarios(problem)
    started = time.monotonic()

    def provenance(extra: dict[str, Any]) -> Provenance:
        return dataclasses.replace(
            old.provenance,
            code_version=code_version(),
            created=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            config={
                **old.provenance.config,
                "reevaluations": config.reevaluations,
                "rebuilt": {
                    "from": str(args.rebuild),
                    "archive": None if args.export is None else str(args.export),
                    "seconds": round(time.monotonic() - started, 1),
                },
                **extra,
            },
        )

    pset = out_of_sample_set(
        problem,
        archive,
        config,
        fresh,
        crosscheck=None if entry.crosscheck is None else entry.crosscheck(fresh),
        as_deployed=(
            None if entry.as_deployed is None else entry.as_deployed(fresh, config.deployed_steps)
        ),
        provenance=provenance,
        deployed_constraints=entry.deployed_constraints,
    )
    write_set(args.output, pset)
    print(f"{args.problem}: {len(pset)} policies ({int(pset.feasible.sum())} feasible)")
    print(f"  wrote {args.output}")
    return 0


#: The release checks' trial length for "keeps driving" (twice the evaluation's).
KEEPS_DRIVING_STEPS = 40_000


def release_check(problem_name: str, path: Path) -> int:
    """``--check SET``: issue #12 item 7's checks of a deployable shuttle-run set.

    On the set's shared cross-check scenarios (its provenance), per feasible policy:
    legs over 40,000 kernel steps, the second half >= 0.8 x the first - 1; pymunk's
    median legs within max(1, 10 %) of the kernel's, power per lap within 5 %, median
    speed (of the applied v over the steps) within 0.03 m/s; zero contacts in pymunk,
    raw and as deployed; and the feasible policies' median speeds span <= 0.25 to
    >= 0.45 m/s. Prints one row per policy and what failed; 1 if anything did.
    """
    from ...sim.kernel import TRACE_LAPS, TRACE_POWER, TRACE_V, KernelBackend  # noqa: PLC0415
    from ...sim.problem import ShuttleRunProblem  # noqa: PLC0415
    from ...sim.pymunk_backend import PymunkBackend  # noqa: PLC0415

    registry = default_registry()
    problem, _ = registry.build(problem_name, ProblemOptions())
    if not isinstance(problem, ShuttleRunProblem) or not problem.rules.deployable:
        raise ConfigError(f"--check is for shuttle-run-deployable, not {problem_name!r}")
    pset = read_set(path)
    cross = pset.provenance.config.get("crosscheck", {})
    seeds = np.array(cross.get("seeds", []), dtype=np.uint64)
    if not len(seeds):
        raise ConfigError(f"{path}: its provenance records no shared cross-check scenarios")
    rows = np.flatnonzero(pset.feasible)
    world, spec, rules = problem.world, problem.spec, problem.rules
    long_rules = dataclasses.replace(rules, steps=KEEPS_DRIVING_STEPS)
    n = len(seeds)
    genomes = np.repeat(pset.params[rows], n, axis=0)
    tiled = np.tile(seeds, len(rows))
    _, trace = KernelBackend().trace(world, spec, genomes, long_rules, tiled)
    half = rules.steps
    first = trace[:, half - 1, TRACE_LAPS]
    second = trace[:, -1, TRACE_LAPS] - first
    k_speed = np.median(trace[:, :half, TRACE_V], axis=1)
    k_legs = first
    k_power = trace[:, half - 1, TRACE_POWER] / np.maximum(first, 1.0)
    pm = PymunkBackend().run_detailed(world, spec, genomes, rules, tiled, record=True)
    p_legs = pm.batch.laps.astype(float)
    p_power = pm.batch.power / np.maximum(p_legs, 1.0)
    p_speed = np.array([np.median(t.v[1:]) for t in pm.trajectories])
    deployed = np.array(cross.get("as_deployed", {}).get("violations", []))
    failures: list[str] = []
    print("policy  legs k/p (median)  2nd half/1st  power/lap k/p  speed k/p  contacts p/dep")
    speeds = []
    for j, row in enumerate(rows):
        sl = slice(j * n, (j + 1) * n)
        kl, pl = float(np.median(k_legs[sl])), float(np.median(p_legs[sl]))
        kp, pp = float(np.median(k_power[sl])), float(np.median(p_power[sl]))
        ks, ps = float(np.median(k_speed[sl])), float(np.median(p_speed[sl]))
        f, s2 = first[sl], second[sl]
        contacts = int((pm.batch.contact_steps[sl] > 0).sum())
        dep = int((deployed[row, :, 1] > 0).sum()) if deployed.size else -1
        speeds.append(ks)
        print(
            f"{row:6d}  {kl:5.1f}/{pl:5.1f}  {np.median(s2):5.1f}/{np.median(f):5.1f}  "
            f"{kp:8.1f}/{pp:8.1f}  {ks:.3f}/{ps:.3f}  {contacts}/{dep}"
        )
        if np.any(s2 < 0.8 * f - 1):
            failures.append(f"policy {row} slows down: second half {s2.tolist()} of {f.tolist()}")
        if abs(kl - pl) > max(1.0, 0.1 * kl):
            failures.append(f"policy {row}: median legs kernel {kl} vs pymunk {pl}")
        if abs(kp - pp) > 0.05 * kp:
            failures.append(f"policy {row}: power per lap kernel {kp:.1f} vs pymunk {pp:.1f}")
        if abs(ks - ps) > 0.03:
            failures.append(f"policy {row}: median speed kernel {ks:.3f} vs pymunk {ps:.3f}")
        if contacts or dep > 0:
            failures.append(f"policy {row}: contacts in pymunk {contacts}, as deployed {dep}")
    if not speeds or min(speeds) > 0.25 or max(speeds) < 0.45:
        failures.append(
            f"median speeds span {min(speeds, default=0):.3f} to {max(speeds, default=0):.3f}"
        )
    for failure in failures:
        print(f"FAIL {failure}")
    print(f"{len(rows)} feasible policies, {len(failures)} failed checks")
    return 1 if failures else 0
