"""The Zenoh link: cost of validating a contract payload, and a flood from another process.

1. Validation (``parse_request``: size, UTF-8, strict JSON schema, duplicate keys) per
   payload class, in µs — the cost every sample that reaches Python pays in the link's
   worker thread (issue J asks for this number).
2. Flood: a client process puts 10,000 messages/s on ``preference/<user>`` for 10 s
   (``--smoke``: 1 s) — refused payloads of every class and valid preferences — against
   the real link over the in-memory control port, with a 50 Hz loop thread beside it.
   Printed: messages offered, let through by Zenoh (downsampling and size limit),
   shed by the link's mailbox, refused, reached the port, the longest port call the
   link made, and how late the loop's ticks started (a "deadline miss" is > 5 ms late).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import pathlib
import subprocess
import sys
import time
from functools import partial

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # run as a script from bench/
    sys.path.insert(0, str(ROOT))

from bench.common import print_table, time_calls  # noqa: E402
from paretochair.daemon.remote import RemoteLink, parse_request  # noqa: E402
from paretochair.daemon.zenoh_config import ZenohSettings  # noqa: E402
from tests.daemon.memport import LoopThread, MemoryPort  # noqa: E402
from tests.daemon.zenoh_flood import HOSTILE  # noqa: E402
from tests.daemon.zenoh_helpers import free_port, loopback  # noqa: E402

CHAIR = "c42"
KEY = f"paretochair/{CHAIR}/preference/alice"
PAYLOADS = {
    "valid preference": b'{"target": {"laps": 0.8, "power_per_lap": 0.2}, "request_id": "r-0001"}',
    "valid, with set_id": b'{"target": {"laps": 0.8, "power_per_lap": 0.2}, '
    b'"request_id": "r-0001", "set_id": "' + b"a" * 64 + b'"}',
    "not JSON": HOSTILE[0],
    "not UTF-8": HOSTILE[1],
    "NaN": HOSTILE[2],
    "out of range": HOSTILE[4],
    "wrong type": HOSTILE[5],
    "unknown key": HOSTILE[6],
    "oversize (5 KB)": HOSTILE[7],
}
DEADLINE = 0.005


def _validate(payload: bytes) -> None:
    with contextlib.suppress(ValueError):
        parse_request(CHAIR, KEY, payload)


def bench_validation(smoke: bool) -> None:
    repeats = 300 if smoke else 20_000
    rows = []
    for name, payload in PAYLOADS.items():
        t = time_calls(partial(_validate, payload), repeats)
        rows.append(
            (name, len(payload), f"{np.median(t) * 1e6:.1f}", f"{np.percentile(t, 99) * 1e6:.1f}")
        )
    print_table(
        "contract payload validation (parse_request), µs per payload",
        ["payload", "bytes", "median", "p99"],
        rows,
    )


def bench_flood(smoke: bool) -> None:
    seconds = 1.0 if smoke else 10.0
    endpoint = loopback(free_port())
    port = MemoryPort(chair_id=CHAIR)
    with (
        LoopThread(port) as loop,
        RemoteLink(ZenohSettings(listen=[endpoint]), CHAIR, port) as link,
    ):
        time.sleep(2.0)  # an idle baseline for the loop's lateness
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "tests.daemon.zenoh_flood",
                "--connect",
                endpoint,
                "--chair",
                CHAIR,
                "--rate",
                "10000",
                "--seconds",
                str(seconds),
                "--valid",
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=300,
            check=True,
        )
        link.close()
        stats = link.stats()
    flood = json.loads(done.stdout.strip().splitlines()[-1])
    due, late = np.array(loop.due), np.array(loop.lateness)
    during = late[(due >= flood["start"]) & (due <= flood["end"])]
    before = late[due < flood["start"] - 0.5]  # the link idle, the flooder not yet started
    tick_cost = np.array(loop.tick_cost)

    def lateness(x: np.ndarray) -> str:
        if len(x) == 0:
            return "-"
        misses = int((x > DEADLINE).sum())
        return f"{np.percentile(x, 99) * 1e3:.2f} / {x.max() * 1e3:.2f} ms, {misses} > 5 ms"

    rows = [
        (
            "messages offered",
            f"{flood['offered']:,}",
            f"{flood['rate']:,.0f}/s over {flood['seconds']:.1f} s",
        ),
        ("let through by Zenoh", f"{stats.arrived:,}", "reached the link's callback"),
        ("dropped by Zenoh", f"{flood['offered'] - stats.arrived:,}", "downsampling, size limit"),
        ("shed by the mailbox", f"{stats.shed:,}", "counted: port.record_shed"),
        ("refused by validation", f"{stats.rejected:,}", "counted: port.record_rejected"),
        ("reached the port", f"{stats.forwarded:,}", f"{stats.accepted:,} accepted"),
        ("longest port call by the link", f"{stats.max_port_call * 1e3:.2f} ms", ""),
        ("loop ticks during the flood", f"{len(during):,}", "50 Hz"),
        ("tick lateness p99 / max, flood", lateness(during), ""),
        ("tick lateness p99 / max, idle", lateness(before), f"{len(before)} ticks before it"),
        ("longest port.tick()", f"{tick_cost.max() * 1e3:.2f} ms", "incl. status callback"),
    ]
    print_table(
        f"flood: 10,000 msg/s for {seconds:g} s on preference/alice (another process)",
        ["", "value", "note"],
        rows,
    )


def main(smoke: bool = False) -> None:
    bench_validation(smoke)
    bench_flood(smoke)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--smoke", action="store_true", help="few repeats and a 1 s flood, for CI")
    main(ap.parse_args().smoke)
