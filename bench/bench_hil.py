"""The HIL node: real-time scheduling jitter, and how much faster than real time it runs.

Jitter: the node paced on the monotonic clock at 100 Hz (its 10 ms step, ``--speed
real-time``) and at 20 Hz (``--speed 0.2``, 50 ms per step), shuttle-run with the
``drive-to-goal`` user; lateness = the moment a step starts minus its deadline. Speed:
the same node unpaced (``--speed max``) — alone on the virtual bus, and with an
in-process "daemon" receiver decoding and validating every frame it sends (both share
the GIL, as a daemon on the same machine would share the cores).
"""

from __future__ import annotations

import argparse
import math
import time

import can

from paretochair.drivers.bus import BusConfig
from paretochair.drivers.e2e import E2EConfig
from paretochair.drivers.receiver import Receiver, ReceiverConfig
from paretochair.sim.hil import HilConfig, HilNode
from paretochair.sim.world import load_world

try:
    from bench.common import print_table
except ImportError:  # run as a script from bench/
    from common import print_table  # type: ignore[no-redef]


def _paced(world_name: str, speed: float, seconds: float) -> list[object]:
    world = load_world(world_name)
    channel = f"bench-hil-paced-{speed}"
    config = HilConfig(joystick="drive-to-goal", speed=speed)
    with HilNode(world, BusConfig(interface="virtual", channel=channel), config) as node:
        summary = node.run(steps=max(1, round(seconds * speed / node.dt)))
    p = summary.pacing
    if p is None:  # pragma: no cover - paced runs always have statistics
        raise RuntimeError("no pacing statistics")
    return [
        f"{1 / p.period:.0f} Hz",
        p.steps,
        f"{p.lateness_p50 * 1e3:.3f}",
        f"{p.lateness_p99 * 1e3:.3f}",
        f"{p.lateness_max * 1e3:.3f}",
        p.overruns,
        p.resyncs,
    ]


def _unpaced(world_name: str, steps: int, with_daemon: bool) -> list[object]:
    world = load_world(world_name)
    channel = f"bench-hil-max-{with_daemon}"
    config = HilConfig(joystick="drive-to-goal", speed=math.inf)
    daemon_bus = can.Bus(interface="virtual", channel=channel) if with_daemon else None
    try:
        rx = (
            Receiver(
                daemon_bus,
                ReceiverConfig(simulation=True, e2e=E2EConfig(timeout_cycles=None)),
            )
            if daemon_bus is not None
            else None
        )
        with HilNode(world, BusConfig(interface="virtual", channel=channel), config) as node:
            node.run(steps=50)  # warm-up: navigation field, caches
            t0 = time.perf_counter()
            summary = node.run(steps=steps)
            wall = time.perf_counter() - t0
            sent = sum(summary.frames_sent.values())
            decoded = "-"
            if rx is not None:
                snap = rx.wait_for(lambda s: s.health.counts.frames >= sent, 60.0)
                wall = time.perf_counter() - t0  # until the daemon has decoded all of it
                decoded = "all" if snap is not None else "no"
                rx.close()
    finally:
        if daemon_bus is not None:
            daemon_bus.shutdown()
    sim = steps * node.dt
    return [
        "node + daemon receiver" if with_daemon else "node alone",
        steps,
        f"{steps / wall:,.0f}",
        f"{sim / wall:.1f}x",
        f"{wall / steps * 1e6:.0f}",
        decoded,
    ]


def main(smoke: bool = False) -> None:
    seconds = 1.0 if smoke else 20.0
    steps = 500 if smoke else 20_000
    rows = [_paced("shuttle-run", 1.0, seconds), _paced("shuttle-run", 0.2, seconds)]
    print_table(
        f"HIL node pacing on the monotonic clock, shuttle-run, {seconds:g} s per rate "
        "(lateness = step start - deadline)",
        ["rate", "steps", "p50 ms", "p99 ms", "max ms", "overruns", "resyncs"],
        rows,
    )
    print_table(
        "HIL node unpaced (--speed max), shuttle-run, drive-to-goal user, 10 ms steps",
        ["setup", "steps", "steps/s", "x real time", "us/step", "decoded"],
        [_unpaced("shuttle-run", steps, False), _unpaced("shuttle-run", steps, True)],
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--smoke", action="store_true")
    main(smoke=ap.parse_args().smoke)
