"""Does diversity survive? Disconnected and multi-region constrained fronts (issue #12).

Problems with a front of separate pieces (:mod:`paretochair.policies.evolve.testproblems`):
ZDT3 (5 pieces, 30 variables), DTLZ7 (4 regions, 3 objectives, 22 variables) and OSY (6
constraints, 5 regions). Each runs over the same seeds with

- NSGA2-LS with re-injection (the default: every |P| children the archive member
  farthest from the population re-enters it when it is farther than the front spacing),
- NSGA2-LS without it (``reinjection=0``),
- NSGA2-LS with re-injection and archive mating 0.2 (a variation's last parent is a
  uniformly drawn archive member with probability 0.2; experimental, off by default),
- pymoo's NSGA-II (population 100, its defaults),

all with SBX + PM only (local search off, so that every variant breeds with the same
operators) and the same evaluation budget; for NSGA2-LS every evaluation made is
counted, dropped children included (the "evals made" column).

A piece is *covered* when some point lies within 2 % of the front's range (Euclidean
after scaling each objective by the front's range) of one of its points. The table
gives the runs whose final archive covers every piece, the runs whose final population
does, the median number of pieces the archive misses, and the hypervolume (reference:
the front's nadir plus 10 % of its range) as median and as a share of NSGA-II's median.
Smoke mode: 2 seeds, ZDT3 only, a small budget.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
from pymoo.algorithms.moo.nsga2 import NSGA2
from pymoo.optimize import minimize

from paretochair.daemon.report.runs import AsPymooProblem
from paretochair.policies.evolve.archive import hypervolume
from paretochair.policies.evolve.config import RunConfig
from paretochair.policies.evolve.engine import NSGA2LS
from paretochair.policies.evolve.executors import InlineExecutor
from paretochair.policies.evolve.runner import evolve, operators_from_config, worker_context
from paretochair.policies.evolve.testproblems import DTLZ7, OSY, ZDT3, pieces_covered

try:
    from bench.common import print_table
except ImportError:  # run as a script from bench/
    from common import print_table  # type: ignore[no-redef]

FloatArray = npt.NDArray[np.float64]

#: A piece counts as covered by a point this close (share of the front's range).
COVER = 0.02


class _Population:
    """Progress receiver that keeps the engine's final population."""

    def __init__(self) -> None:
        self.f = np.zeros((0, 0))
        self.cv = np.zeros(0)
        self.reinjected = 0

    def start_run(self, run: int, runs: int, engine: NSGA2LS) -> None:
        pass

    def update(self, run: int, engine: NSGA2LS) -> None:
        pass

    def end_run(self, run: int, engine: NSGA2LS, reason: str) -> None:
        _, self.f, self.cv = engine.population
        self.reinjected = engine.reinjected


def run_problem(problem: Any, evaluations: int, seeds: Sequence[int]) -> list[tuple[object, ...]]:
    """One table: a row per variant."""
    pieces = problem.front_pieces()
    front = np.vstack(pieces)
    span = np.where(np.ptp(front, axis=0) > 0, np.ptp(front, axis=0), 1.0)
    reference = front.max(axis=0) + 0.1 * span
    stats: dict[str, dict[str, list[float]]] = {}
    for variant in ("re-injection", "none", "archive mating 0.2", "NSGA-II"):
        rows: dict[str, list[float]] = {
            k: [] for k in ("archive", "population", "missed", "hv", "evals", "seconds", "re")
        }
        for seed in seeds:
            t0 = time.monotonic()
            if variant == "NSGA-II":
                done = minimize(
                    AsPymooProblem(problem, seed),
                    NSGA2(pop_size=100),
                    ("n_eval", evaluations),
                    seed=seed,
                )
                f = np.asarray(done.pop.get("F"))
                cv = np.asarray(done.pop.get("CV"), dtype=np.float64).reshape(-1)
                final = np.asarray(done.F).reshape(-1, front.shape[1])
                archive_f = final
                made = float(done.algorithm.evaluator.n_eval)
                population_f = f[cv <= 0]
                reinjected = 0
            else:
                config = RunConfig(
                    problem=problem.name,
                    seed=seed,
                    evaluations=evaluations,
                    workers=0,
                    local_search="off",
                    reinjection=0 if variant == "none" else None,
                    archive_mating=0.2 if variant == "archive mating 0.2" else 0.0,
                )
                operators = operators_from_config(problem, config)
                keeper = _Population()
                with InlineExecutor(worker_context(problem, operators)) as executor:
                    result = evolve(
                        problem,
                        config,
                        executor,
                        reference_point=reference,
                        operators=operators,
                        progress=keeper,
                    )
                feasible = result.violations.sum(axis=1) <= 0
                archive_f = result.values[feasible]
                made = float(result.evaluations_made)
                population_f = keeper.f[keeper.cv <= 0]
                reinjected = keeper.reinjected
            rows["seconds"].append(time.monotonic() - t0)
            in_archive = pieces_covered(archive_f, pieces, COVER)
            rows["archive"].append(float(in_archive == len(pieces)))
            rows["population"].append(
                float(pieces_covered(population_f, pieces, COVER) == len(pieces))
            )
            rows["missed"].append(float(len(pieces) - in_archive))
            rows["hv"].append(hypervolume(archive_f, reference))
            rows["evals"].append(made)
            rows["re"].append(float(reinjected))
            print(
                f"  {problem.name} {variant} seed {seed}: {in_archive}/{len(pieces)} pieces",
                file=sys.stderr,
                flush=True,
            )
        stats[variant] = rows
    nsga = float(np.median(stats["NSGA-II"]["hv"]))
    table: list[tuple[object, ...]] = []
    for variant, rows in stats.items():
        hv = float(np.median(rows["hv"]))
        table.append(
            (
                variant,
                f"{int(sum(rows['archive']))}/{len(seeds)}",
                f"{int(sum(rows['population']))}/{len(seeds)}",
                f"{np.median(rows['missed']):g}",
                f"{hv:.5g}",
                f"{hv / nsga:.3f}" if nsga > 0 else "",
                f"{np.median(rows['evals']):.0f}",
                f"{np.median(rows['re']):.0f}",
                f"{np.mean(rows['seconds']):.1f}",
            )
        )
    return table


def main(smoke: bool = False, argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--smoke", action="store_true", help="2 seeds, ZDT3, small budget, for CI")
    ap.add_argument("--seeds", type=int, default=None, help="seeds (default 10)")
    args = ap.parse_args(argv if argv is not None else [])
    smoke = smoke or args.smoke
    seeds = range(args.seeds if args.seeds is not None else (2 if smoke else 10))
    problems: list[tuple[Any, int]] = (
        [(ZDT3(), 2_000)] if smoke else [(ZDT3(), 10_000), (DTLZ7(), 20_000), (OSY(), 20_000)]
    )
    for problem, evaluations in problems:
        pieces = len(problem.front_pieces())
        print_table(
            f"{problem.name}: {pieces} pieces, {evaluations} evaluations, {len(seeds)} seeds, "
            "SBX + PM",
            [
                "variant",
                "archive: all pieces",
                "population: all pieces",
                "pieces missed",
                "median HV",
                "HV / NSGA-II",
                "evals made",
                "re-injected",
                "s/run",
            ],
            run_problem(problem, evaluations, seeds),
        )


if __name__ == "__main__":
    main(argv=sys.argv[1:])
