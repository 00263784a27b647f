"""A hostile Zenoh client as its own process: floods a chair's request keys.

``python -m tests.daemon.zenoh_flood --connect EP --chair ID --user U --rate 10000
--seconds 10 [--valid] [--final JSON]`` puts a cycle of refused payloads (not JSON, not
UTF-8, NaN, out of range, oversize, wrong types) — and, with ``--valid``, valid
preferences too — on ``preference/<U>`` at ``--rate`` messages/s, then (``--final``) one
last valid preference after a pause long enough for the chair's rate limit. Prints one
JSON line: messages offered, seconds, achieved rate.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import zenoh

from paretochair.daemon.contract import key
from paretochair.daemon.zenoh_config import ClientSettings, client_config

#: Payloads the chair must refuse, one of each class.
HOSTILE: tuple[bytes, ...] = (
    b"not json at all",
    b"\xff\xfe\x00garbage",
    b'{"target": {"laps": NaN, "power_per_lap": 1}, "request_id": "nan"}',
    b'{"target": {"laps": Infinity, "power_per_lap": 1}, "request_id": "inf"}',
    b'{"target": {"laps": 1.5, "power_per_lap": 1}, "request_id": "range"}',
    b'{"target": {"laps": "fast", "power_per_lap": 1}, "request_id": "type"}',
    b'{"target": {"laps": 1, "power_per_lap": 1}, "request_id": "x", "extra": 1}',
    b'{"target": {"laps": 1}, "request_id": "' + b"x" * 5000 + b'"}',
)


def valid(i: int) -> bytes:
    """A valid preference whose target moves with ``i``."""
    w = (i % 101) / 100
    body = {"target": {"laps": w, "power_per_lap": 1.0 - w}, "request_id": f"f{i}"}
    return json.dumps(body).encode()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--connect", required=True)
    ap.add_argument("--chair", default="c42")
    ap.add_argument("--user", default="alice")
    ap.add_argument("--password-file")
    ap.add_argument("--rate", type=float, default=10_000.0)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--valid", action="store_true", help="mix valid preferences in")
    ap.add_argument("--final", help="a last valid preference (JSON) after the flood")
    ap.add_argument("--pause", type=float, default=0.5, help="seconds before --final")
    args = ap.parse_args()
    settings = ClientSettings(
        connect=[args.connect], user=args.user, password_file=args.password_file
    )
    target = key(args.chair, "preference", args.user)
    cycle = [*HOSTILE, *(valid(i) for i in range(len(HOSTILE)))] if args.valid else list(HOSTILE)
    with zenoh.open(client_config(settings)) as session:
        publisher = session.declare_publisher(target)
        time.sleep(0.5)  # let the chair's subscriber declaration arrive
        offered = 0
        start = time.monotonic()
        end = start + args.seconds
        batch = max(1, int(args.rate / 1000))  # paced per millisecond
        while (now := time.monotonic()) < end:
            due = int((now - start) * args.rate) - offered
            for _ in range(min(due, 10 * batch)):
                publisher.put(cycle[offered % len(cycle)])
                offered += 1
            if due <= 0:
                time.sleep(0.0005)
        elapsed = time.monotonic() - start
        if args.final:
            time.sleep(args.pause)
            publisher.put(args.final.encode())
            time.sleep(0.2)
    report = {
        "offered": offered,
        "seconds": elapsed,
        "rate": offered / elapsed,
        "start": start,  # time.monotonic(): CLOCK_MONOTONIC, the same in every process
        "end": start + elapsed,
    }
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
