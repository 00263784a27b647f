"""pymunk backend speed on the shuttle-run, 5 segments x 8 rays (DESIGN.md §7).

Reports whole trials (chair-steps/s through ``PymunkBackend.run``, the number the fast
kernel's "≥ 500× pymunk" target is measured against) and the single-chair parts: one
40-ray scan, one control step, one step of a drive-to-goal joystick run.
"""

from __future__ import annotations

import argparse
import time
from functools import partial

import numpy as np

from paretochair.sim.drive import JoystickDriver, drive
from paretochair.sim.joystick import DriveToGoalUser
from paretochair.sim.pymunk_backend import PymunkBackend, PymunkChair
from paretochair.sim.shuttle import ShuttleRules, policy_spec
from paretochair.sim.world import load_world

try:
    from bench.common import print_table, time_calls
except ImportError:  # run as a script from bench/
    from common import print_table, time_calls  # type: ignore[no-redef]


def main(smoke: bool = False) -> None:
    world = load_world("shuttle-run")
    spec = policy_spec(world)
    rng = np.random.default_rng(0)
    steps = 100 if smoke else 2000
    rows = []
    for batch in (1, 8):
        genomes = rng.uniform(spec.lower, spec.upper, (batch, spec.n_params))
        seeds = np.arange(batch, dtype=np.uint64)
        t0 = time.perf_counter()
        PymunkBackend().run(world, spec, genomes, ShuttleRules(steps=steps), seeds)
        elapsed = time.perf_counter() - t0
        rows.append((f"backend.run, B={batch}", f"{batch * steps / elapsed:,.0f}", "", ""))
    t0 = time.perf_counter()
    result = drive(world, JoystickDriver(DriveToGoalUser(world), world.chair), steps)
    elapsed = time.perf_counter() - t0
    rows.append(("drive, drive-to-goal user", f"{result.steps / elapsed:,.0f}", "", ""))
    chair = PymunkChair(world)
    repeats = 200 if smoke else 5000
    for label, fn in (("scan (40 rays)", chair.scan), ("step", partial(chair.step, 0.3, 0.1))):
        t = time_calls(fn, repeats)
        rows.append((label, "", f"{np.median(t) * 1e6:.1f}", f"{np.percentile(t, 99) * 1e6:.1f}"))
    print_table(
        f"pymunk backend, shuttle-run, {world.laser.segments} x "
        f"{world.laser.rays_per_segment} rays, {steps} steps",
        ["what", "chair-steps/s", "median µs", "p99 µs"],
        rows,
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--smoke", action="store_true", help="short runs, for CI")
    main(ap.parse_args().smoke)
