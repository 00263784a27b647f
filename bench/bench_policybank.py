"""PolicyBank step time for 10, 50 and 200 RNN policies (DESIGN.md §7: 200 ≤ 1 ms, aim 100 µs)."""

from __future__ import annotations

import argparse
from functools import partial

import numpy as np

from paretochair.policies.bank import PolicyBank
from paretochair.policies.rnn import RNNSpec

try:
    from bench.common import print_table, time_calls
except ImportError:  # run as a script from bench/
    from common import print_table, time_calls  # type: ignore[no-redef]


def main(smoke: bool = False) -> None:
    spec = RNNSpec()
    rng = np.random.default_rng(0)
    repeats = 200 if smoke else 20_000
    rows = []
    for n in (10, 50, 200):
        bank = PolicyBank(spec, rng.uniform(spec.lower, spec.upper, (n, spec.n_params)))
        obs = rng.uniform(0, 4, 5)
        t = time_calls(partial(bank.step, obs), repeats)
        rows.append(
            (
                n,
                f"{np.median(t) * 1e6:.1f}",
                f"{np.percentile(t, 99) * 1e6:.1f}",
                "yes" if np.median(t) <= 1e-3 else "NO",
            )
        )
    print_table(
        "PolicyBank.step (µs), 4 hidden, 5 inputs, 2 outputs",
        ["policies", "median", "p99", "≤ 1 ms"],
        rows,
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--smoke", action="store_true", help="few repeats, for CI")
    main(ap.parse_args().smoke)
