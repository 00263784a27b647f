"""The real daemon process under a flood, and how fast it stops.

1. Flood: ``paretochair run --sim shuttle-run --sim-speed 1`` with its Zenoh session on
   loopback; another process puts 10,000 messages/s on ``preference/mallory`` for 10 s
   (``--smoke``: 1 s) — refused payloads of every class mixed with valid preferences —,
   then one last valid preference. Printed: messages offered, let through to the daemon
   by Zenoh, shed by its mailbox, refused, reached the control port; the daemon's own
   ``deadline_misses`` counter; and the command frames as the simulated chair received
   them — per 20 ms tick, from the clock frame that made it due to its command — during
   the flood and over as long an idle stretch before it (a deadline miss: > 5 ms, or no
   command before the next tick).
2. Stop: SIGTERM while the scripted user drives; wall seconds from the signal to
   standstill (the audit log's ``standstill``) and from standstill to the process's exit.
"""

from __future__ import annotations

import argparse
import pathlib
import signal
import sys
import tempfile
import time
from datetime import datetime

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # run as a script from bench/
    sys.path.insert(0, str(ROOT))

import zenoh  # noqa: E402

from bench.common import print_table  # noqa: E402
from tests.daemon.daemon_proc import (  # noqa: E402
    DEADLINE,
    CommandTiming,
    daemon_process,
    flood_the_daemon,
    late,
)
from tests.daemon.zenoh_helpers import StatusCollector, plain_config  # noqa: E402


def _timing(t: CommandTiming | None) -> str:
    if t is None or not t.lateness:
        return "-"
    x = np.array(t.lateness) * 1e3
    return (
        f"{late(t)} of {t.ticks} ticks; p50 {np.median(x):.2f}, p99 {np.percentile(x, 99):.2f}, "
        f"max {x.max():.2f} ms; longest gap {t.max_gap * 1e3:.1f} ms"
    )


def _verdict(flood: CommandTiming, idle: CommandTiming | None) -> str:
    if idle is not None and late(idle) > 0:
        return (
            f"this machine misses {DEADLINE * 1e3:.0f} ms with no flood: "
            "the flood's figure cannot be judged here"
        )
    return "no deadline miss under the flood" if late(flood) == 0 else "DEADLINE MISSES"


def bench_flood(smoke: bool) -> None:
    seconds = 1.0 if smoke else 10.0
    with tempfile.TemporaryDirectory(prefix="bench-service-") as tmp:
        f = flood_the_daemon(pathlib.Path(tmp), rate=10_000, seconds=seconds, baseline=seconds)
    rows = [
        ("messages offered", f"{f.offered:,}", f"{f.offered / f.seconds:,.0f}/s"),
        ("let through by Zenoh", f"{f.reached_python:,}", "downsampling, size limit"),
        ("shed by the mailbox", f"{f.shed:,}", "status.shed"),
        ("refused with a reason", f"{f.refused:,}", "status.rejected"),
        ("reached the control port", f"{f.reached_port:,}", "the audit log"),
        ("longest port call", f"{f.max_port_call * 1e3:.2f} ms", "the link's, audit log"),
        ("last valid preference in force", str(f.final["target"]), ""),
        ("daemon's deadline_misses", f"{f.daemon_misses}", f"over {f.ticks} ticks"),
        (f"at the chair, > {DEADLINE * 1e3:.0f} ms late: flood", _timing(f.timing), ""),
        (f"at the chair, > {DEADLINE * 1e3:.0f} ms late: idle", _timing(f.idle), "just before"),
        ("motor controller time-outs", "0" if "command timeouts 0" in f.output else "SOME", ""),
        ("verdict", _verdict(f.timing, f.idle), ""),
    ]
    print_table(
        f"the real daemon (--sim-speed 1) under 10,000 msg/s for {seconds:g} s",
        ["", "value", "note"],
        rows,
    )


def bench_stop(smoke: bool) -> None:
    rows = []
    for sig in (signal.SIGTERM,) if smoke else (signal.SIGTERM, signal.SIGINT):
        with tempfile.TemporaryDirectory(prefix="bench-service-") as tmp:
            with daemon_process(pathlib.Path(tmp), args=("--joystick", "drive-to-goal")) as daemon:
                with zenoh.open(plain_config(daemon.endpoint)) as session:
                    StatusCollector(session).wait_for(lambda s: s["v"] > 0.2, timeout=60)
                sent = time.time()
                code = daemon.stop(sig)
                ended = time.time()
                (still,) = daemon.events("standstill")
            at = datetime.fromisoformat(still.utc.replace("Z", "+00:00")).timestamp()
            rows.append((sig.name, code, f"{at - sent:.3f}", f"{ended - at:.3f}"))
    print_table(
        "stop while driving: wall seconds",
        ["signal", "exit", "signal -> standstill", "standstill -> exit"],
        rows,
    )


def main(smoke: bool = False) -> None:
    bench_flood(smoke)
    bench_stop(smoke)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--smoke", action="store_true", help="a 1 s flood and one stop, for CI")
    main(ap.parse_args().smoke)
