"""Policy switching through the daemon (paper §4.4, Fig. 9; issue #15 item 5).

The continuous run of ``paretochair demo``: the daemon and the simulated chair on a
python-can ``virtual`` bus, every frame E2E-protected, the caregiver changing the
preference A → C → B through the daemon's control port, at ``--sim-speed max`` (the
simulator waits for each command, so the speed factor is what the machine gives, and
is stated). Everything is read back from the frames that crossed the bus. The run is
*valid* only with zero motor command time-outs and zero deadline misses; the figure
and the text say whether it was.
"""

from __future__ import annotations

import numpy as np

from ...sim.world import load_world
from ..commands.demo import PHASES, drive_phases, shipped_set_path
from .budget import Budgets
from .document import Document, subplots
from .record import ExperimentRecord, metered

#: Width of the moving average of the speed profile, s.
SMOOTHING_S = 10.0
#: The paper's continuous run: 40 minutes, 33 laps, no obstacle hit.
PAPER_MINUTES, PAPER_LAPS = 40, 33


def run_switching(
    doc: Document, budgets: Budgets, records: list[ExperimentRecord]
) -> list[tuple[str, str, str]]:
    """Item 5: the run, its figure and its table; the paper-vs-ours rows."""
    doc.heading("Policy switching through the daemon (paper Fig. 9)")
    with metered("switching through the daemon", records) as meter:
        done = drive_phases(
            shipped_set_path(),
            load_world("shuttle-run"),
            doc.out / "switching",
            budgets.switching_minutes,
        )
        meter.simulated_steps = int(done.sim_time / 0.02)
        meter.settings = {
            "minutes per phase": f"{budgets.switching_minutes:g}",
            "speed": "max (as fast as daemon and simulator go)",
            "speed factor": f"{done.speed_factor:.1f}",
            "seed": "none: the noise-free course is deterministic",
        }
    valid = done.timeouts == 0 and done.deadline_misses == 0
    verdict = (
        "VALID (0 command time-outs, 0 deadline misses)"
        if valid
        else f"NOT VALID: {done.timeouts} command time-outs, {done.deadline_misses} deadline misses"
    )
    traj = done.trajectory
    fig, ax = subplots(figsize=(9, 3.8))
    dt = float(np.median(np.diff(traj.t))) if len(traj.t) > 1 else 0.02
    width = max(1, round(SMOOTHING_S / dt))
    smooth = np.convolve(traj.v, np.ones(width) / width, mode="same")
    ax.plot(traj.t / 60, traj.v, color="0.8", lw=0.5, label="odometry")
    ax.plot(traj.t / 60, smooth, color="C0", label=f"moving average {SMOOTHING_S:g} s")
    for t, preset, row in zip(done.starts, PHASES, done.rows, strict=True):
        ax.axvline(t / 60, color="k", ls="--")
        ax.annotate(f"{preset.name} (policy {row.policy})", (t / 60, 0.62), fontsize=8)
    ax.set_ylim(0, 0.7)
    ax.set_xlabel("simulated minutes")
    ax.set_ylabel("v, m/s")
    ax.set_title(
        f"A → C → B through the daemon over CAN, {done.speed_factor:.1f}× real time: {verdict}"
    )
    ax.legend(fontsize=8, loc="lower right")
    doc.figure(fig, "switching", "Speed profile of the continuous run with switches (Fig. 9).")
    total = done.end - done.starts[0]
    doc.text(
        f"{len(PHASES)} phases of {budgets.switching_minutes:g} simulated minutes "
        f"({total / 60:.1f} min in all, at {done.speed_factor:.1f}× real time: "
        f"{done.sim_time:.0f} s simulated in {done.wall_time:.0f} s), the shipped set, the "
        "daemon's default presets careful → fast → balanced (A → C → B), autonomous mode, "
        f"read back from `switching/frames.blf`. **{verdict}.**"
    )
    doc.table(
        ["phase", "policy", "legs", "median v m/s", "power", "contacts"],
        [
            [
                r.name,
                "-" if r.policy is None else str(r.policy),
                str(r.laps),
                doc.number(r.median, ".3f"),
                doc.number(r.power, ".0f"),
                str(r.contacts),
            ]
            for r in done.rows
        ],
    )
    legs = sum(r.laps for r in done.rows)
    contacts = sum(r.contacts for r in done.rows)
    return [
        (
            "switching run: laps, contacts",
            f"{PAPER_LAPS} laps in {PAPER_MINUTES} min, no obstacle hit",
            f"{legs} legs in {total / 60:.1f} min, {contacts} contact steps; {verdict}",
        )
    ]
