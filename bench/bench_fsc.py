"""FSC evaluation speed and accuracy on the shipped MR-POMDPs (DESIGN.md §3).

Tables: exact evaluation per genome (single, batched) and value+gradient; the paper's
Fig. 4 simulation (5000 days x 50 repetitions); enumeration of deterministic FSCs; the
analytic gradient's relative error against central differences.
"""

from __future__ import annotations

import argparse
import time
from functools import partial

import numpy as np

from paretochair.policies.fsc import FSCEvaluator, simulate, spec_for
from paretochair.policies.fsc_deterministic import enumerate_front
from paretochair.policies.mrpomdp import load_model

try:
    from bench.common import print_table, time_calls
except ImportError:  # run as a script from bench/
    from common import print_table, time_calls  # type: ignore[no-redef]


def _evaluation(smoke: bool) -> None:
    repeats = 20 if smoke else 300
    rows = []
    for name in ("tiger", "anthrax"):
        model = load_model(name)
        for n in (2, 5, 10):
            spec = spec_for(model, n)
            evaluator = FSCEvaluator(model, spec)
            rng = np.random.default_rng(n)
            batch = rng.uniform(spec.lower, spec.upper, (64, spec.n_params))
            one = batch[:1]
            w = np.ones(model.n_objectives)
            t1 = np.median(time_calls(partial(evaluator.batch_genome_values, one), repeats))
            t64 = np.median(
                time_calls(partial(evaluator.batch_genome_values, batch), repeats // 4 + 1)
            )
            tg = np.median(time_calls(partial(evaluator.value_and_gradient, batch[0], w), repeats))
            rows.append(
                (
                    name,
                    n,
                    spec.n_params,
                    f"{t1 * 1e6:.0f}",
                    f"{t64 / 64 * 1e6:.1f}",
                    f"{64 / t64:,.0f}",
                    f"{tg * 1e6:.0f}",
                )
            )
    print_table(
        "Exact FSC evaluation (median)",
        [
            "model",
            "nodes",
            "params",
            "batch 1 µs",
            "batch 64 µs/genome",
            "genomes/s",
            "value+grad µs",
        ],
        rows,
    )


def _simulation(smoke: bool) -> None:
    model = load_model("anthrax")
    rows = []
    for n in (2, 5):
        spec = spec_for(model, n)
        genome = np.random.default_rng(n).uniform(-3, 3, spec.n_params)
        days = 500 if smoke else 5000
        t0 = time.perf_counter()
        simulate(model, spec, genome, days, 50, np.random.default_rng(0))
        dt = time.perf_counter() - t0
        rows.append((n, days, 50, f"{dt:.3f}", f"{days * 50 / dt / 1e6:.2f}"))
    print_table(
        "Monte-Carlo simulation, anthrax (paper Fig. 4 is 5000 days x 50)",
        ["nodes", "days", "repetitions", "seconds", "M run-days/s"],
        rows,
    )


def _enumeration(smoke: bool) -> None:
    rows = []
    for name in ("tiger", "anthrax"):
        model = load_model(name)
        for n in (1, 2) if smoke else (1, 2, 3):
            t0 = time.perf_counter()
            front = enumerate_front(model, n)
            dt = time.perf_counter() - t0
            rows.append((name, n, f"{front.count:,}", len(front), f"{dt:.3f}"))
    print_table(
        "Enumerating every deterministic FSC",
        ["model", "nodes", "controllers", "non-dominated", "seconds"],
        rows,
    )


def _gradient_accuracy(smoke: bool) -> None:
    rows = []
    for name in ("tiger", "anthrax"):
        model = load_model(name)
        for n in (1, 3) if smoke else (1, 2, 3, 5):
            spec = spec_for(model, n)
            evaluator = FSCEvaluator(model, spec)
            rng = np.random.default_rng(100 + n)
            genome = rng.uniform(-3, 3, spec.n_params)
            w = rng.normal(size=model.n_objectives)
            _, grad = evaluator.value_and_gradient(genome, w)
            h = 1e-4
            fd = np.array(
                [
                    (w @ evaluator.values(genome + h * e) - w @ evaluator.values(genome - h * e))
                    / (2 * h)
                    for e in np.eye(spec.n_params)
                ]
            )
            err = np.linalg.norm(grad - fd) / np.linalg.norm(fd)
            rows.append((name, model.discount, n, spec.n_params, f"{err:.1e}"))
    print_table(
        "Analytic gradient vs central differences (h = 1e-4), relative error in norm",
        ["model", "gamma", "nodes", "params", "rel. error"],
        rows,
    )


def main(smoke: bool = False) -> None:
    _evaluation(smoke)
    _simulation(smoke)
    _enumeration(smoke)
    _gradient_accuracy(smoke)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--smoke", action="store_true", help="few repeats, for CI")
    main(ap.parse_args().smoke)
