"""``paretochair demo``: the daemon driving the simulated chair over CAN — no hardware needed.

What ``make demo`` runs. The daemon (``paretochair run``'s :class:`~..service.Daemon`, with
the shipped Pareto set and the example config's defaults) and the simulated chair (the
HIL node, pymunk physics) run in this process on a python-can ``virtual`` channel at
``--sim-speed max``; every frame crosses the virtual bus with its E2E protection. The
simulated person does what a user does at the chair: resets the e-stop latch with the
key, holds the profile button twice at standstill (manual → shared → autonomous), and
holds the enable button so the policy may drive. A caregiver then changes the preference
three times through the daemon's control port — the entry point the Zenoh subscriber
calls — in the paper's order A → C → B (§4.4, Fig. 9): careful, fast, balanced.

Afterwards everything is read back from the frames that crossed the bus (the node's
frame log, ``frames.blf``): per phase the policy the daemon drove with (its status
frames), the laps and the median speed and power (odometry, dead-reckoned), the stop
reasons (status frames) — plus the contacts, which only the simulator knows. It draws
``course.png`` (the dead-reckoned path coloured by speed) and ``speed.png`` (speed over
time, the switches marked) and writes ``trajectory.csv``.
"""

from __future__ import annotations

import argparse
import collections
import functools
import math
import sys
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import can
import numpy as np
import yaml

from ...drivers.codec import Codec
from ...drivers.decoder import Accepted, FrameDecoder
from ...drivers.e2e import E2EConfig
from ...drivers.messages import DaemonStatus, Odometry, SimClock, VelocityCommand
from ...policies.setfile import load_set_file
from ...sim.hil import HilConfig
from ...sim.render import render_course, render_speed
from ...sim.trajectory import Trajectory
from ...sim.world import World, load_world
from ..config import DaemonConfig, ModeSettings, Preset, load_config
from ..contract import PreferencePayload
from ..errors import DaemonError
from ..limits import ClinicianLimits
from ..loop import TickReport
from ..retrace import Pose, advance
from ..service import Daemon
from ..simulation import InProcessChair
from . import help_of

#: The shipped set (package data of ``paretochair.sim``).
SHIPPED_SET = "sets/shuttle-run.json"
#: The caregiver's three requests, in the paper's order A -> C -> B: the config's presets
#: (``modes.presets``, careful, fast, balanced), so the demo asks what the chair's own
#: profile button would.
PHASES: tuple[Preset, ...] = ModeSettings().presets
#: The person at the chair (simulated seconds): reset key, then the profile button twice.
RESET_AT, RESET_HOLD = 0.3, 0.3
PROFILE_PRESSES = (1.5, 3.5)
PROFILE_HOLD = 1.2
#: The first preference is sent at this time; the phases follow back to back.
FIRST_PHASE_AT = 6.0
#: Power constants of the shuttle-run (paper §4.2), per 50 ms control step.
ALPHA = BETA = 5.0
POWER_STEP = 0.05


def shipped_set_path() -> Path:
    """Where the shipped shuttle-run Pareto set is installed."""
    return Path(str(resources.files("paretochair.sim").joinpath(SHIPPED_SET)))


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``demo`` sub-command."""
    p = sub.add_parser(
        "demo",
        help=help_of("demo"),
    )
    p.add_argument("--set", default=None, help="Pareto set file (default: the shipped one)")
    p.add_argument("--world", default="shuttle-run", help="world (default: shuttle-run)")
    p.add_argument(
        "--minutes", type=float, default=3.0, help="simulated minutes per phase (default 3)"
    )
    p.add_argument("--out", default="out/demo", help="directory for the pictures, logs, config")
    p.set_defaults(handler=run)


def demo_config(out: Path, set_path: Path) -> Path:
    """Write the demo's config and limits files into ``out``; the config's path.

    The config is the example config's defaults (``systemd/paretochair.example.yaml``)
    with the shipped set, the demo's presets, a virtual bus and a state directory here.
    """
    limits = ClinicianLimits(
        v_max=0.6,
        v_reverse_max=0.3,
        omega_max_deg=45.0,
        accel_max=0.5,
        jerk_max=2.0,
        alpha_max_deg=90.0,
        dead_band_min=5.0,
    )
    (out / "limits.yaml").write_text(yaml.safe_dump(limits.model_dump(), sort_keys=False))
    config = DaemonConfig(
        chair_id="demo-chair",
        limits="limits.yaml",
        pareto_set=str(set_path.resolve()),
        state_dir="state",
    ).model_dump(mode="json")
    config["bus"] = {"interface": "virtual", "channel": "demo"}
    config["modes"]["presets"] = [p.model_dump() for p in PHASES]
    path = out / "config.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path


@dataclass
class _Watch:
    """What the daemon decided, tick by tick (interventions, from its decisions)."""

    limited: collections.Counter[str] = field(default_factory=collections.Counter)
    ticks: int = 0

    def __call__(self, report: TickReport) -> None:
        self.ticks += 1
        why = report.decision.limited_by
        if why is not None:
            self.limited[why.split(" ")[0]] += 1


@dataclass(frozen=True, eq=False)
class PhasedRun:
    """The three phases as they crossed the bus (what :func:`drive_phases` returns)."""

    rows: list[PhaseRow]
    """One row per phase, in the order A -> C -> B."""
    frames: Frames
    """The decoded frame log."""
    trajectory: Trajectory
    """The dead-reckoned path (odometry frames), contacts from the simulator."""
    starts: list[float]
    """Simulated start time of each phase, s."""
    end: float
    """Simulated end of the run, s."""
    sim_time: float
    """Simulated seconds."""
    wall_time: float
    """Wall seconds."""
    speed_factor: float
    """Simulated over wall time."""
    timeouts: int
    """The motor controller's command time-outs."""
    deadline_misses: int
    """The daemon's late ticks."""
    watch: _Watch
    """The envelope's interventions, tick by tick."""
    log_path: Path
    """The frame log."""


def drive_phases(set_path: Path, world: World, out: Path, minutes: float) -> PhasedRun:
    """Drive the three phases through the daemon over the virtual bus; read them back.

    Raises:
        DaemonError: on a bad ``minutes``; the daemon's and the set loader's errors.
    """
    if not (math.isfinite(minutes) and minutes > 0):
        raise DaemonError(f"--minutes must be > 0, got {minutes}")
    out.mkdir(parents=True, exist_ok=True)
    loaded = load_config(demo_config(out, set_path))
    phase_s = minutes * 60.0
    starts = [FIRST_PHASE_AT + i * phase_s for i in range(len(PHASES))]
    end = starts[-1] + phase_s
    log_path = out / "frames.blf"
    watch = _Watch()
    with (
        InProcessChair(world, _hil_config(), 0.02, log_path=log_path) as chair,
        Daemon(loaded, bus=chair.daemon_bus(), simulation=True) as daemon,
    ):
        daemon.loop.observe(watch)
        _script(chair, daemon, starts, end)
        chair.start(daemon.loop)
        daemon.run()
        chair.stop()
        truth = chair.node.trajectory()
        summary = chair.node.summary()
        misses = daemon.loop.deadline_misses
    frames = read_frames(log_path)
    return PhasedRun(
        rows=_phase_rows(world, frames, truth, starts, end),
        frames=frames,
        trajectory=frames.trajectory(world, truth),
        starts=starts,
        end=end,
        sim_time=summary.sim_time,
        wall_time=summary.wall_time,
        speed_factor=summary.speed_factor,
        timeouts=summary.motor.timeouts,
        deadline_misses=misses,
        watch=watch,
        log_path=log_path,
    )


def run(args: argparse.Namespace) -> int:
    """Drive the three phases through the daemon, print what the bus shows, draw it."""
    set_path = Path(args.set) if args.set else shipped_set_path()
    set_file = load_set_file(set_path)  # refuse a broken set here, naming the file
    pset = set_file.pset
    world = load_world(args.world)
    out = Path(args.out)
    done = drive_phases(set_path, world, out, args.minutes)
    print(
        f"{set_path.name}: {len(pset)} policies ({int(pset.feasible.sum())} feasible), "
        f"evolved for {pset.provenance.problem} with {pset.provenance.evaluations} evaluations"
    )
    print(
        f"daemon + simulated chair ({world.name}) over the virtual CAN bus: "
        f"{done.sim_time:.0f} s simulated in {done.wall_time:.0f} s "
        f"({done.speed_factor:.1f}x real time), {args.minutes:g} min per phase, autonomous"
    )
    _print_table(done.rows, pset.values)
    _print_safety(done.frames, done.watch, done.timeouts, done.deadline_misses)
    trajectory = done.trajectory.save(out / "trajectory.csv")
    switches = [
        (t, f"{p.name} (policy {r.policy})")
        for t, p, r in zip(done.starts, PHASES, done.rows, strict=True)
    ]
    course = render_course(world, out / "course.png", done.trajectory)
    speed = render_speed(done.trajectory, out / "speed.png", switches=switches)
    for path in (trajectory, course, speed, done.log_path):
        print(f"wrote {path}")
    return 0


def _hil_config() -> HilConfig:
    return HilConfig(joystick="none", speed=math.inf, enable_button=True)


def _script(chair: InProcessChair, daemon: Daemon, starts: list[float], end: float) -> None:
    node = chair.node
    chair.at(RESET_AT, "e-stop reset key", lambda: node.hold_estop_reset(RESET_HOLD))
    for at in PROFILE_PRESSES:
        chair.at(at, "profile button", lambda: node.press_profile(PROFILE_HOLD))
    for i, (at, preset) in enumerate(zip(starts, PHASES, strict=True)):
        payload = PreferencePayload(target=preset.target, request_id=f"demo-{i}-{preset.name}")
        chair.at(at, f"preference {preset.name}", functools.partial(_request, daemon, payload))
    chair.at(end, "end", daemon.request_stop)


def _request(daemon: Daemon, payload: PreferencePayload) -> None:
    outcome = daemon.port.request_preference("caregiver", payload, "demo script")
    if not outcome.accepted:
        print(f"preference {payload.request_id} refused: {outcome.reason}", file=sys.stderr)


# --------------------------------------------------------------------------- the bus, read back


@dataclass
class Frames:
    """The decoded frames of the log, each with the simulated time before it."""

    odometry: np.ndarray
    """(N, 3): time, v, omega."""
    commands: np.ndarray
    """(N, 4): time, v, omega, drive_enable."""
    status: list[tuple[float, DaemonStatus]]
    """(time, value) of every DaemonStatus frame."""

    def trajectory(self, world: World, truth: Trajectory) -> Trajectory:
        """The dead-reckoned path (odometry frames); contacts and legs from the simulator.

        The bus carries no pose, and a dead-reckoned path drifts: over a 13-minute phase
        it passed the goal circles by and counted 4 legs where the chair drove some 30.
        So the goals reached are the simulator's, like the contacts.
        """
        t, v, w = self.odometry[:, 0], self.odometry[:, 1], self.odometry[:, 2]
        start = world.start
        pose = Pose(start.x, start.y, start.theta)
        xs, ys, ths = [pose.x], [pose.y], [pose.theta]
        for k in range(1, len(t)):
            pose = advance(pose, v[k - 1], w[k - 1], t[k] - t[k - 1])
            xs.append(pose.x)
            ys.append(pose.y)
            ths.append(pose.theta)
        x, y = np.array(xs), np.array(ys)
        contact = np.interp(t, truth.t, truth.contact.astype(float)) > 0
        # the simulator's legs at each odometry frame: its newest step at or before it
        at = np.clip(np.searchsorted(truth.t, t, side="right") - 1, 0, max(len(truth) - 1, 0))
        lap = truth.lap[at] if len(truth) else np.zeros(len(t), dtype=np.int64)
        return Trajectory(
            t=t,
            x=x,
            y=y,
            theta=np.array(ths),
            v=v,
            omega=w,
            contact=contact,
            lap=lap,
            world=world.name,
            world_sha256=truth.world_sha256,
            control_period=float(np.median(np.diff(t))) if len(t) > 1 else 0.0,
        )


def read_frames(path: Path) -> Frames:
    """Decode a frame log with the DBC; each frame takes the SimClock time before it."""
    codec = Codec()
    decoder = FrameDecoder(codec, E2EConfig(timeout_cycles=None), simulation=True)
    now = 0.0
    odometry: list[tuple[float, float, float]] = []
    commands: list[tuple[float, float, float, float]] = []
    status: list[tuple[float, DaemonStatus]] = []
    with can.LogReader(str(path)) as reader:
        for msg in reader:
            outcome = decoder.feed(msg, now)
            if not isinstance(outcome, Accepted):
                continue
            value = outcome.value
            if isinstance(value, SimClock):
                now = value.time
            elif isinstance(value, Odometry):
                odometry.append((now, value.v, value.omega))
            elif isinstance(value, VelocityCommand):
                commands.append((now, value.v, value.omega, float(value.drive_enable)))
            elif isinstance(value, DaemonStatus):
                status.append((now, value))
    return Frames(np.array(odometry).reshape(-1, 3), np.array(commands).reshape(-1, 4), status)


@dataclass(frozen=True)
class PhaseRow:
    """What one phase did, read back from the bus."""

    name: str
    """The preset's name."""
    policy: int | None
    """The policy the daemon drove with most (its status frames); None: none drove."""
    laps: int
    """Legs completed in the phase (the simulator's goals reached)."""
    median: float
    """Median forward speed, m/s (odometry)."""
    power: float
    """Σ 5|v| + 5|ω| per 50 ms step over the phase (odometry)."""
    contacts: int
    """Steps in contact (the simulator's)."""


def _phase_rows(
    world: World, frames: Frames, truth: Trajectory, starts: list[float], end: float
) -> list[PhaseRow]:
    traj = frames.trajectory(world, truth)
    rows = []
    bounds = [*starts, end]
    for i, preset in enumerate(PHASES):
        lo, hi = bounds[i], bounds[i + 1]
        sel = (traj.t >= lo) & (traj.t < hi)
        policies = collections.Counter(
            s.active_policy for t, s in frames.status if lo <= t < hi and s.policy_active
        )
        v, w = traj.v[sel], traj.omega[sel]
        dt = np.diff(traj.t[sel], prepend=lo) if sel.any() else np.zeros(0)
        in_truth = (truth.t >= lo) & (truth.t < hi)
        rows.append(
            PhaseRow(
                name=preset.name,
                policy=policies.most_common(1)[0][0] if policies else None,
                laps=int(traj.lap[sel][-1] - traj.lap[sel][0]) if sel.any() else 0,
                median=float(np.median(v)) if len(v) else 0.0,
                power=float(np.sum((ALPHA * np.abs(v) + BETA * np.abs(w)) * dt / POWER_STEP)),
                contacts=int(np.count_nonzero(truth.contact[in_truth])),
            )
        )
    return rows


def _print_table(rows: list[PhaseRow], values: np.ndarray) -> None:
    print(
        f"\n{'phase':9} {'policy':>6} {'laps':>5} {'median m/s':>10} {'power':>9} {'contacts':>8}"
    )
    for r in rows:
        policy = "-" if r.policy is None else str(r.policy)
        print(
            f"{r.name:9} {policy:>6} {r.laps:>5} {r.median:>10.3f} {r.power:>9.0f} {r.contacts:>8}"
        )
    print(
        f"{'total':9} {'':>6} {sum(r.laps for r in rows):>5} {'':>10} "
        f"{sum(r.power for r in rows):>9.0f} {sum(r.contacts for r in rows):>8}"
    )


def _print_safety(frames: Frames, watch: _Watch, timeouts: int, misses: int) -> None:
    reasons = collections.Counter(str(s.stop_reason) for _, s in frames.status)
    total = max(1, len(frames.status))
    shares = ", ".join(f"{r} {100 * n / total:.1f} %" for r, n in reasons.most_common())
    print(f"\nstop reasons (status frames): {shares}")
    if watch.ticks:
        limited = ", ".join(
            f"{why} {100 * n / watch.ticks:.1f} %" for why, n in watch.limited.most_common()
        )
        print(f"envelope interventions (share of ticks): {limited or 'none'}")
    print(f"motor command time-outs {timeouts}, deadline misses {misses}")
