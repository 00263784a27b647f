"""Pareto set file and selector costs: encode/decode, atomic write, selection (ms).

The daemon loads a set at start and on SIGHUP, and selects only when a preference
arrives, so none of this is on the control tick; the numbers show it stays far from
mattering (a 200-policy shuttle-run set).
"""

from __future__ import annotations

import argparse
import tempfile
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np

from paretochair.policies.objectives import Constraint, Objective
from paretochair.policies.paretoset import ChairLimits, ParetoSet, Provenance
from paretochair.policies.rnn import RNNSpec
from paretochair.policies.selector import AchievementSelector, NearestSelector, normalised_front
from paretochair.policies.setfile import decode_set, encode_set, write_set

try:
    from bench.common import print_table, time_calls
except ImportError:  # run as a script from bench/
    from common import print_table, time_calls  # type: ignore[no-redef]


def _set(n: int) -> ParetoSet:
    rng = np.random.default_rng(0)
    spec = RNNSpec()
    return ParetoSet(
        objectives=(Objective("laps", "max"), Objective("power", "min"), Objective("speed", "max")),
        spec=spec,
        params=rng.uniform(spec.lower, spec.upper, (n, spec.n_params)),
        values=rng.uniform(0, 13, (n, 3)),
        spread=rng.uniform(0, 1, (n, 3)),
        constraints=(Constraint("collisions"),),
        violations=(rng.random((n, 1)) < 0.2).astype(float),
        control_period=0.05,
        limits=ChairLimits(),
        provenance=Provenance("shuttle-run", seed=0),
    )


def main(smoke: bool = False) -> None:
    repeats = 5 if smoke else 50
    rows = []
    for n in (50, 200):
        pset = _set(n)
        data = encode_set(pset, b"k" * 32)
        pref = {"laps": 0.8, "power": 0.4, "speed": 0.6}
        with tempfile.TemporaryDirectory() as tmp:
            cases: list[tuple[str, Callable[[], object]]] = [
                ("encode + sign", partial(encode_set, pset, b"k" * 32)),
                ("decode + verify", partial(decode_set, data, "bench", b"k" * 32)),
                ("write_set (fsync)", partial(write_set, Path(tmp) / "s.json", pset)),
                ("normalised_front", partial(normalised_front, pset)),
                ("select nearest", partial(NearestSelector().select, pset, pref)),
                ("select asf", partial(AchievementSelector().select, pset, pref)),
            ]
            for name, fn in cases:
                t = time_calls(fn, repeats, warmup=2)
                rows.append((n, name, f"{np.median(t) * 1e3:.3f}", f"{t.max() * 1e3:.3f}"))
    print_table(
        f"Pareto set file and selector (ms), file of 200 policies = {len(data) // 1024} KiB",
        ["policies", "operation", "median", "max"],
        rows,
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--smoke", action="store_true", help="few repeats, for CI")
    main(ap.parse_args().smoke)
