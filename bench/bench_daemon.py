"""The daemon's control tick on this machine: compute latency, input age and CPU share.

The real :class:`~paretochair.daemon.service.Daemon` (the example config's defaults, a
Pareto set of 10, 50 or 200 policies, command ticks at 20, 50 or 100 Hz) runs its control
loop on the monotonic clock while a sender feeds its receiver the chair's frames over
python-can's ``virtual`` bus at the DBC periods, E2E counters and CRCs included. The
simulated person resets the e-stop latch, then holds the profile button twice at
standstill (manual -> shared -> autonomous) with the enable button held, so every
measured tick runs the whole path: modes, a policy step every 50 ms (all policies),
the selector, the envelope with its zones, the command and status frames, the loop's
observers (the port's status, the latch store).

Measured, per tick, in a window that starts once the chair is autonomous:

- **compute latency**: from the loop's call of ``Receiver.snapshot()`` to the return of
  ``CommandWriter.send()`` for that tick's command. The start is stamped by a wrapper
  around the daemon receiver's ``snapshot`` (a few µs of its own, in the loop thread);
  the end is the loop's own stamp taken right after ``send`` returns
  (``TickReport.lateness`` + due time).
- **input age**: ``Snapshot.taken_at`` minus the listener's monotonic stamp of the
  newest input the tick reads (e-stop, reset, joystick, ranges, odometry, battery). The
  sender and the loop run on independent schedules, so within a run this is mostly
  their phase (anywhere in 0-10 ms, the joystick's period); its tail shows a late
  sender or a late reader.
- **CPU share**: CPU seconds over the window's wall seconds, per thread
  (``time.pthread_getcpuclockid``), so the sender's work is not charged to the daemon:
  ``loop`` is the control loop's thread; ``daemon`` adds the daemon's CAN reader (its
  python-can Notifier thread, which decodes and validates every frame); ``sender`` is
  the sender's threads; ``process`` is everything (``time.process_time``).
- **garbage collections** (``gc.callbacks``): how many full (generation 2) collections
  fell into the window and the longest pause of any. A collection stops every thread;
  the probes keep plain floats in arrays, so they add nothing for it to traverse.

A second table replays the ticks of a run through a fresh ``Controller`` in one thread,
as ``paretochair replay-ticks`` does (same decisions, bit for bit): the tick's own cost
without the bus, the other threads or the collector. A third times a full garbage
collection of this process's heap (which holds what a daemon process holds: the same
modules, a built daemon), as is and after ``gc.freeze()`` (which moves everything that
exists to a generation the collector no longer traverses; the daemon does not call it
today).

Senders:

- ``frames``: the chair's other nodes (e-stop, joystick, range node, motor controller)
  as one light thread of :class:`~paretochair.drivers.writer.FrameWriter` sends every
  10 ms. Odometry follows the daemon's last command the way the envelope's model of the
  motor controller expects (read from the loop, not from the bus); the five range
  segments are a synthetic scene, each sweeping 1.3-3.9 m. Closest to the chair, where
  the senders are other hardware: only this thread (a few % of a core) shares the
  interpreter with the daemon.
- ``hil``: the HIL node (pymunk physics of shuttle-run, its own receiver) paced in real
  time in the same process (the daemon on the monotonic clock); its physics shares the
  GIL with the daemon.

Rates other than the DBC's 50 Hz come from ``Daemon(command_period=...)``. The stopping
budget refuses the default 0.6 m/s at 20 Hz (``v_max <= a_hold·(0.5 s - t_stale -
T_cmd)`` = 0.58 m/s), so the 20 Hz rows run with ``envelope.v_max`` = 0.55 m/s. Sets of
other sizes than the shipped 32 repeat its policies in order (10: the first ten). A
stale-input stop during the warm-up latches the e-stop (the daemon's own rule);
such a case is run again, and the table says so.

The 1-minute load average is printed with every row: the machine is shared, and other
jobs' load shows up as wake-up lateness and in the latency's tail.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import functools
import gc
import logging
import math
import os
import tempfile
import threading
import time
import uuid
from array import array
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, replace
from pathlib import Path

import can
import numpy as np
import yaml

from paretochair.daemon.commands.demo import demo_config, shipped_set_path
from paretochair.daemon.config import ChairSettings, load_config
from paretochair.daemon.inputs import TickInput
from paretochair.daemon.limits import load_limits
from paretochair.daemon.loop import TickReport
from paretochair.daemon.reasons import Stop
from paretochair.daemon.service import Daemon, build_runner
from paretochair.daemon.simulation import InProcessChair
from paretochair.daemon.tick import Controller
from paretochair.daemon.timing import derive_timing
from paretochair.drivers.codec import Codec, RangeBinding
from paretochair.drivers.messages import (
    Battery,
    EStopReset,
    EStopState,
    EStopSwitch,
    Joystick,
    MessageValue,
    Mode,
    NodeState,
    Odometry,
    RangeGroup,
    RangeSegment,
    VelocityCommand,
)
from paretochair.drivers.receiver import Receiver, Snapshot
from paretochair.drivers.writer import FrameWriter
from paretochair.policies.paretoset import ParetoSet
from paretochair.policies.setfile import load_set_file, read_set, write_set
from paretochair.sim.hil import HilConfig
from paretochair.sim.pacing import StepPacer
from paretochair.sim.world import load_world

try:
    from bench.common import print_table
except ImportError:  # run as a script from bench/
    from common import print_table  # type: ignore[no-redef]

RATES_HZ = (20, 50, 100)
POLICY_COUNTS = (10, 50, 200)
#: Targets of issue 9: compute p99 with 50 policies at 50 Hz, and CPU at 50 Hz.
TARGET_P99 = 1e-3
TARGET_CPU = 0.10
#: envelope.v_max where the default 0.6 m/s does not fit the stopping budget (20 Hz).
SLOW_TICK_V_MAX = 0.55
#: The nodes of the chair the frame generator stands in for.
CHAIR_NODES = ("EStop", "Joystick", "Ranges", "Motor")
#: The generator's step: the shortest DBC period (joystick), which divides every other.
STEP = 0.01
#: Attempts at a case whose chair was held for most of the window.
MAX_ATTEMPTS = 3


@dataclass(frozen=True)
class Script:
    """What the simulated person does, in seconds after the sender started."""

    reset_at: float = 0.3
    """The e-stop reset key is turned ..."""
    reset_hold: float = 0.3
    """... and held this long."""
    profile_hold: float = 1.0
    """The config's ``modes.profile_hold``."""
    pause: float = 0.5
    """Between the steps, s."""

    @property
    def presses(self) -> tuple[tuple[float, float], ...]:
        """(start, duration) of the two long presses of the profile button."""
        hold = self.profile_hold + 0.2
        first = self.reset_at + self.reset_hold + self.pause
        return ((first, hold), (first + hold + self.pause, hold))

    @property
    def autonomous_at(self) -> float:
        """When the chair should be autonomous (the second press has cycled the mode)."""
        start, hold = self.presses[1]
        return start + hold + self.pause


#: The smoke runs' person: quicker, with a shorter profile hold than the config's 1 s.
SMOKE_SCRIPT = Script(reset_at=0.15, reset_hold=0.25, profile_hold=0.2, pause=0.25)


@dataclass(frozen=True)
class Case:
    """One measured configuration."""

    sender: str
    """``frames`` or ``hil``."""
    rate_hz: int
    """Command ticks per second."""
    policies: int
    """Policies in the set."""


@dataclass(frozen=True)
class Result:
    """One case, measured over its window."""

    case: Case
    compute: np.ndarray
    """Compute latency of every tick, s."""
    age: np.ndarray
    """Age of the newest input at every snapshot, s."""
    stepped: np.ndarray
    """The policies stepped at the tick (bool)."""
    autonomous: float
    """Share of ticks in autonomous mode."""
    driving: float
    """Share of ticks with ``drive_enable``."""
    stops: collections.Counter[str]
    """Ticks held, by their first stop reason."""
    cpu: dict[str, float]
    """CPU share of one core by thread group."""
    misses: int
    """Late or skipped ticks (the loop's own count)."""
    gc_pauses: np.ndarray
    """Every garbage collection in the window: (generation, seconds) rows."""
    run_gc: tuple[int, float]
    """Collections while the loop ran (warm-up included): full ones, the longest of any, s."""
    stale_ticks: int
    """Ticks held for a missing e-stop frame or a stale input once all should be trusted."""
    stale_after_gc: int
    """Of those, ticks that came within 250 ms of the end of a collection of >= 20 ms."""
    load: tuple[float, float]
    """1-minute load average at the window's start and end."""
    pressure: float
    """CPU pressure at the window's start (``/proc/pressure/cpu``, some avg10, %)."""
    v_max: float
    """envelope.v_max of the run."""
    config_path: Path
    """The run's config file."""
    window: tuple[float, float]
    """The measured window, monotonic s."""
    inputs: tuple[TickInput, ...] = ()
    """Every tick's inputs from the start, when recorded (for :func:`replay`)."""
    notes: tuple[str, ...] = ()
    """What went wrong on the way (attempts given up, stale-input stops)."""


def newest_stamp(snap: Snapshot) -> float:
    """The listener's stamp of the newest input a tick reads from ``snap``."""
    newest = -math.inf
    for item in (snap.estop, snap.estop_reset, snap.joystick, snap.odometry, snap.battery):
        if item is not None and item.stamp > newest:
            newest = item.stamp
    for group in snap.ranges.values():
        newest = max(newest, group.stamp)
    return newest


# --------------------------------------------------------------------------- the probes


class Probe:
    """Stamps the control loop's snapshot calls and pairs them with the tick's report.

    Wraps the daemon receiver's ``snapshot`` (calls from other threads pass through
    unrecorded) and observes the loop; both run in the loop's thread, so a snapshot and
    the report that follows belong to the same tick. It keeps plain floats in arrays,
    so that it adds nothing for the garbage collector to traverse (unless ``record``:
    then it keeps every tick's inputs too).
    """

    def __init__(
        self, receiver: Receiver, loop_thread: threading.Thread, *, record: bool = False
    ) -> None:
        self._take = receiver.snapshot
        self._thread = loop_thread
        self._record = record
        self._called = math.nan
        self._taken = math.nan
        self._newest = math.nan
        self.columns = {name: array("d") for name in TICK_COLUMNS}
        self.stops: collections.Counter[str] = collections.Counter()
        self.inputs: list[TickInput] = []
        self.window = (math.inf, math.inf)
        self.trusted_from = math.inf
        """Monotonic time from which every input should be trusted (the reset is done)."""
        self.stale_at = array("d")
        """When ticks since ``trusted_from`` were held for a missing e-stop frame or a
        stale input (monotonic s)."""
        # an instance attribute shadows the method for this receiver only
        setattr(receiver, "snapshot", self._snapshot)  # noqa: B010

    def _snapshot(self) -> Snapshot:
        called = time.monotonic()
        snap = self._take()
        if threading.current_thread() is self._thread:
            self._called, self._taken, self._newest = called, snap.taken_at, newest_stamp(snap)
        return snap

    def observe(self, report: TickReport) -> None:
        """Loop observer: file the tick if it is in the window."""
        called, self._called = self._called, math.nan
        d = report.decision
        if self._record:
            self.inputs.append(report.inputs)
        if called >= self.trusted_from and _STALE & set(d.stops):
            self.stale_at.append(called)
        start, end = self.window
        if not start <= called <= end:
            return
        row = (
            called,
            d.now + report.lateness,
            self._taken - self._newest,
            float(d.policy_stepped),
            float(d.mode is Mode.AUTONOMOUS),
            float(d.command.drive_enable),
        )
        for column, value in zip(self.columns.values(), row, strict=True):
            column.append(value)
        if d.stops:
            self.stops[str(d.stops[0])] += 1


TICK_COLUMNS = ("called", "sent", "age", "stepped", "autonomous", "driving")
_STALE = {Stop.ESTOP_MISSING, Stop.STALE_INPUT}


class GcWatch:
    """Every garbage collection while installed: when, which generation, how long."""

    def __init__(self) -> None:
        self.rows = array("d")
        self._began = 0.0

    def _callback(self, phase: str, info: dict[str, int]) -> None:
        now = time.monotonic()
        if phase == "start":
            self._began = now
        else:
            self.rows.extend((self._began, float(info["generation"]), now - self._began))

    def __enter__(self) -> GcWatch:
        """Install."""
        gc.callbacks.append(self._callback)
        return self

    def __exit__(self, *exc: object) -> None:
        """Remove."""
        gc.callbacks.remove(self._callback)

    def since(self, start: float) -> tuple[int, float]:
        """Full collections that began at or after ``start``, and the longest of any, s."""
        rows = np.frombuffer(self.rows, dtype=np.float64).reshape(-1, 3)
        rows = rows[rows[:, 0] >= start]
        return int(np.count_nonzero(rows[:, 1] == 2)), float(rows[:, 2].max(initial=0.0))

    def preceded(self, times: np.ndarray, within: float, pause: float) -> int:
        """How many of ``times`` came at most ``within`` s after a collection of >= ``pause``."""
        rows = np.frombuffer(self.rows, dtype=np.float64).reshape(-1, 3)
        ends = (rows[:, 0] + rows[:, 2])[rows[:, 2] >= pause]
        if not len(ends) or not len(times):
            return 0
        gap = times[:, None] - ends[None, :]
        return int(np.count_nonzero(((gap >= 0) & (gap <= within)).any(axis=1)))

    def between(self, start: float, end: float) -> np.ndarray:
        """(generation, seconds) of the collections that began in [start, end]."""
        rows = np.frombuffer(self.rows, dtype=np.float64).reshape(-1, 3)
        inside = (rows[:, 0] >= start) & (rows[:, 0] <= end)
        return rows[inside, 1:].copy()


# --------------------------------------------------------------------------- the frame generator


class FrameSource:
    """The chair's other nodes as one light sender thread (see the module docstring).

    Args:
        bus: Where to send.
        codec: The protocol.
        chair: The chair's settings (its motor controller's ramps, its laser).
        script: The person at the chair.
    """

    def __init__(self, bus: can.BusABC, codec: Codec, chair: ChairSettings, script: Script) -> None:
        self._writer = FrameWriter(bus, codec)
        self._codec = codec
        self._chair = chair
        self._script = script
        self.command: Callable[[], VelocityCommand | None] = lambda: None
        """Where the motor controller reads the command it follows (set by the caller)."""
        self._v = 0.0
        self._w = 0.0
        self._t = 0.0
        self._stop = threading.Event()
        self._schedule = self._build_schedule()
        self.error: Exception | None = None
        """What stopped the sender thread, if anything did."""
        self.thread = threading.Thread(target=self._run, name="bench-frame-source", daemon=True)

    def _build_schedule(self) -> list[tuple[int, int, Callable[[], list[MessageValue]]]]:
        """(every k-th step, at phase, producer) of every message the chair's nodes send."""
        producers: list[tuple[str, int, Callable[[], list[MessageValue]]]] = [
            (EStopState.MESSAGE, 0, lambda: [EStopState(EStopSwitch.RELEASED)]),
            (EStopReset.MESSAGE, 0, self._reset),
            (Joystick.MESSAGE, 0, self._joystick),
            (RangeGroup.MESSAGE, 0, self._ranges),
            (Odometry.MESSAGE, 0, lambda: [Odometry(self._v, self._w)]),
            (Battery.MESSAGE, 0, lambda: [Battery(90, False)]),
        ]
        for i, node in enumerate(CHAIR_NODES):
            beat = self._codec.heartbeat(node, NodeState.OPERATIONAL, 0.0)
            # heartbeats of independent nodes are not in phase on a real bus
            producers.append((self._codec.spec_for(beat).name, i, self._heartbeat(node)))
        schedule = []
        for name, phase, produce in producers:
            every = round(self._codec.protocol.message(name).cycle_time / STEP)
            schedule.append((every, phase % every, produce))
        return schedule

    def _heartbeat(self, node: str) -> Callable[[], list[MessageValue]]:
        def produce() -> list[MessageValue]:
            return [self._codec.heartbeat(node, NodeState.OPERATIONAL, self._t)]

        return produce

    def _reset(self) -> list[MessageValue]:
        s = self._script
        return [EStopReset()] if s.reset_at <= self._t <= s.reset_at + s.reset_hold else []

    def _joystick(self) -> list[MessageValue]:
        profile = any(start <= self._t <= start + hold for start, hold in self._script.presses)
        return [Joystick(0, 0, True, profile)]

    def _ranges(self) -> list[MessageValue]:
        binding = self._codec.bindings[RangeGroup.MESSAGE]
        if not isinstance(binding, RangeBinding):  # pragma: no cover - the DBC binds it so
            raise TypeError("the protocol's Ranges message is not a segment-group message")
        out: list[MessageValue] = []
        for group, signals in sorted(binding.groups.items()):
            segments = []
            for i, _, _ in signals:
                d = 2.6 + 1.3 * math.sin(2 * math.pi * self._t / 6.0 + 1.3 * i)
                segments.append(RangeSegment(i, round(d, 2), i < self._chair.laser.segments))
            out.append(RangeGroup(group, tuple(segments)))
        return out

    def _follow(self) -> None:
        """One step of the motor controller as the envelope models it."""
        cmd = self.command()
        chair = self._chair
        if cmd is not None and cmd.drive_enable:
            v, w, a, alpha = cmd.v, cmd.omega, chair.accel_max, chair.alpha_max
        else:
            v, w, a, alpha = 0.0, 0.0, chair.hold_decel, chair.hold_alpha_decel
        self._v += min(max(v - self._v, -a * STEP), a * STEP)
        self._w += min(max(w - self._w, -alpha * STEP), alpha * STEP)

    def _run(self) -> None:
        pacer = StepPacer(STEP)
        pacer.start()
        k = 0
        try:
            while pacer.wait(self._stop):
                self._follow()
                for every, phase, produce in self._schedule:
                    if k % every == phase:
                        for value in produce():
                            self._writer.send(value)
                k += 1
                self._t = k * STEP
        except Exception as err:  # the daemon would see stale inputs: say why instead
            self.error = err

    def start(self) -> None:
        """Start sending."""
        self.thread.start()

    def stop(self) -> None:
        """Stop sending and wait for the thread.

        Raises:
            RuntimeError: the thread failed (the measurement is void).
        """
        self._stop.set()
        if self.thread.is_alive():
            self.thread.join(timeout=5.0)
        if self.error is not None:
            raise RuntimeError(f"the frame generator failed: {self.error}") from self.error


# --------------------------------------------------------------------------- one case


def policy_set(shipped: ParetoSet, n: int) -> ParetoSet:
    """A set of ``n`` policies: the shipped ones in order, repeated as needed."""
    rows = np.resize(np.arange(len(shipped)), n)
    return dataclasses.replace(
        shipped,
        params=shipped.params[rows],
        values=shipped.values[rows],
        spread=shipped.spread[rows],
        violations=shipped.violations[rows],
        quantiles=None if shipped.quantiles is None else shipped.quantiles[rows],
        violated=None if shipped.violated is None else shipped.violated[rows],
    )


def write_case_config(
    directory: Path, pset: ParetoSet, *, v_max: float | None, profile_hold: float
) -> Path:
    """The demo's config (the example config's defaults) for ``pset``, with overrides."""
    directory.mkdir(parents=True, exist_ok=True)
    set_path = directory / "set.json"
    write_set(set_path, pset)
    path = demo_config(directory, set_path)
    doc = yaml.safe_load(path.read_text())
    doc["modes"]["profile_hold"] = profile_hold
    if v_max is not None:
        doc["envelope"]["v_max"] = v_max
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def v_max_for(rate_hz: int) -> float | None:
    """The envelope.v_max override a rate needs (None: the default fits)."""
    return SLOW_TICK_V_MAX if rate_hz < 50 else None


class CpuClocks:
    """CPU seconds of thread groups and of the process, read together."""

    def __init__(self, groups: dict[str, Sequence[threading.Thread]]) -> None:
        self._clocks = {
            name: [time.pthread_getcpuclockid(t.ident) for t in threads if t.ident is not None]
            for name, threads in groups.items()
        }

    def read(self) -> dict[str, float]:
        """CPU seconds so far, by group, and ``process``."""
        out = {name: sum(map(_cpu, clocks)) for name, clocks in self._clocks.items()}
        out["process"] = time.process_time()
        return out


def _cpu(clock: int) -> float:
    try:
        return time.clock_gettime(clock)
    except OSError:  # the thread has ended
        return 0.0


@contextmanager
def _sender(
    case: Case, script: Script, chair: ChairSettings, codec: Codec
) -> Iterator[tuple[can.BusABC, Callable[[Daemon], None], list[threading.Thread]]]:
    """The sender of ``case``: the daemon's bus, a starter, and the sender's threads."""
    with ExitStack() as stack:
        before = set(threading.enumerate())
        threads: list[threading.Thread] = []
        if case.sender == "hil":
            sim = stack.enter_context(
                InProcessChair(
                    load_world("shuttle-run"),
                    HilConfig(joystick="none", speed=1.0, enable_button=True),
                    1.0 / case.rate_hz,
                )
            )
            node = sim.node
            sim.at(script.reset_at, "reset key", lambda: node.hold_estop_reset(script.reset_hold))
            for start, hold in script.presses:
                sim.at(start, "profile button", functools.partial(node.press_profile, hold))
            threads += [t for t in threading.enumerate() if t not in before]  # node's reader

            def start_hil(_: Daemon) -> None:
                running = set(threading.enumerate())
                sim.start()
                threads.extend(t for t in threading.enumerate() if t not in running)

            yield sim.daemon_bus(), start_hil, threads
            return
        channel = f"bench-daemon-{uuid.uuid4().hex[:8]}"
        node_bus = can.Bus(interface="virtual", channel=channel)
        stack.callback(node_bus.shutdown)
        daemon_bus = can.Bus(interface="virtual", channel=channel)
        stack.callback(daemon_bus.shutdown)
        source = FrameSource(node_bus, codec, chair, script)
        stack.callback(source.stop)
        threads.append(source.thread)

        def start_frames(daemon: Daemon) -> None:
            loop = daemon.loop

            def last_command() -> VelocityCommand | None:
                last = loop.last
                return None if last is None else last.decision.command

            source.command = last_command
            source.start()

        yield daemon_bus, start_frames, threads


def run_case(
    case: Case, work: Path, *, seconds: float, script: Script, record: bool = False
) -> Result:
    """Run ``case`` and measure its window (see the module docstring).

    Args:
        case: What to run.
        work: A directory for the case's config, set and state.
        seconds: Length of the measured window.
        script: The person at the chair.
        record: Keep the window's tick inputs (for :func:`replay`).
    """
    shipped = read_set(shipped_set_path())
    v_max = v_max_for(case.rate_hz)
    path = write_case_config(
        work / f"{case.sender}-{case.rate_hz}hz-{case.policies}-{record}",
        policy_set(shipped, case.policies),
        v_max=v_max,
        profile_hold=script.profile_hold,
    )
    loaded = load_config(path)
    codec = Codec()
    with (
        _sender(case, script, loaded.config.chair, codec) as (bus, start_sender, sender),
        GcWatch() as gc_watch,
    ):
        gc.collect()  # the previous cases' garbage is not this case's to collect
        before = set(threading.enumerate())
        with Daemon(loaded, bus=bus, command_period=1.0 / case.rate_hz) as daemon:
            reader = [t for t in threading.enumerate() if t not in before]
            loop_thread = threading.Thread(target=daemon.run, name="bench-control-loop")
            probe = Probe(daemon.receiver, loop_thread, record=record)
            daemon.loop.observe(probe.observe)
            t0 = time.monotonic()
            probe.trusted_from = t0 + script.reset_at + script.reset_hold + 0.1
            start_sender(daemon)
            loop_thread.start()
            try:
                _sleep_until(t0 + script.autonomous_at)
                clocks = CpuClocks({"loop": [loop_thread], "reader": reader, "sender": sender})
                load0 = os.getloadavg()[0]
                pressure = cpu_pressure()
                misses0 = daemon.loop.deadline_misses + daemon.ticker.skipped
                cpu0, start = clocks.read(), time.monotonic()
                probe.window = (start, math.inf)
                time.sleep(seconds)
                cpu1, end = clocks.read(), time.monotonic()
                probe.window = (start, end)
                misses = daemon.loop.deadline_misses + daemon.ticker.skipped - misses0
                load1 = os.getloadavg()[0]
            finally:
                daemon.request_stop()
                loop_thread.join(timeout=15.0)
    wall = end - start
    cpu = {k: (cpu1[k] - cpu0[k]) / wall for k in cpu0}
    cpu["daemon"] = cpu["loop"] + cpu["reader"]
    col = {name: np.frombuffer(a, dtype=np.float64) for name, a in probe.columns.items()}
    stale_at = np.frombuffer(probe.stale_at, dtype=np.float64)
    return Result(
        case=case,
        compute=col["sent"] - col["called"],
        age=col["age"].copy(),
        stepped=col["stepped"] > 0,
        autonomous=float(col["autonomous"].mean()) if len(col["called"]) else 0.0,
        driving=float(col["driving"].mean()) if len(col["called"]) else 0.0,
        stops=probe.stops,
        cpu=cpu,
        misses=misses,
        gc_pauses=gc_watch.between(start, end),
        run_gc=gc_watch.since(t0),
        stale_ticks=len(stale_at),
        stale_after_gc=gc_watch.preceded(stale_at, 0.25, 0.02),
        load=(load0, load1),
        pressure=pressure,
        v_max=v_max or 0.6,
        config_path=path,
        window=(start, end),
        inputs=tuple(probe.inputs),
    )


def measure(
    case: Case,
    work: Path,
    *,
    seconds: float,
    script: Script,
    record: bool = False,
    attempts: int = MAX_ATTEMPTS,
) -> Result:
    """:func:`run_case`, again (``attempts`` in all) while the chair was not driving autonomously.

    A stale-input stop during the warm-up latches the e-stop (the daemon's rule), and the
    window would then time held ticks only; every attempt given up is noted.
    """
    notes: list[str] = []
    attempt = 0
    while True:
        attempt += 1
        r = run_case(case, work / f"try{attempt}", seconds=seconds, script=script, record=record)
        if (r.autonomous >= 0.5 and r.driving >= 0.5) or attempt >= attempts:
            return replace(r, notes=(*notes, *_stale_note(r)))
        held = ", ".join(f"{why} {n}" for why, n in r.stops.most_common(2))
        notes.append(
            f"attempt {attempt} given up: autonomous {r.autonomous:.0%}, "
            f"driving {r.driving:.0%} ({held or 'no stop'})"
        )
        notes += _stale_note(r)


def _stale_note(r: Result) -> list[str]:
    if not r.stale_ticks:
        return []
    full, longest = r.run_gc
    return [
        f"{r.stale_ticks} ticks held for a missing or stale input after the reset, "
        f"{r.stale_after_gc} of them within 250 ms of a garbage collection of >= 20 ms "
        f"(while the loop ran: {full} full collections, the longest of any "
        f"{longest * 1e3:.0f} ms)"
    ]


def cpu_pressure() -> float:
    """Share of the last 10 s some task waited for a CPU, % (NaN where PSI is missing)."""
    try:
        line = Path("/proc/pressure/cpu").read_text().splitlines()[0]
    except (OSError, IndexError):
        return math.nan
    fields = dict(f.split("=") for f in line.split()[1:])
    return float(fields.get("avg10", "nan"))


def _sleep_until(deadline: float) -> None:
    remaining = deadline - time.monotonic()
    if remaining > 0:
        time.sleep(remaining)


# --------------------------------------------------------------------------- report


def _us(values: np.ndarray, q: float | None) -> str:
    if values.size == 0:
        return "-"
    v = values.max() if q is None else np.percentile(values, q)
    return f"{v * 1e6:.0f}"


def _ms(values: np.ndarray, q: float | None) -> str:
    if values.size == 0:
        return "-"
    v = values.max() if q is None else np.percentile(values, q)
    return f"{v * 1e3:.2f}"


def _row(r: Result) -> list[object]:
    compute, age = r.compute, r.age
    gen2 = r.gc_pauses[r.gc_pauses[:, 0] == 2] if len(r.gc_pauses) else r.gc_pauses
    worst_gc = r.gc_pauses[:, 1].max() if len(r.gc_pauses) else 0.0
    return [
        f"{r.case.rate_hz} Hz",
        r.case.policies,
        len(compute),
        _us(compute, 50),
        _us(compute, 99),
        _us(compute, None),
        _us(compute[r.stepped], 50),
        _ms(age, 50),
        _ms(age, 99),
        _ms(age, None),
        r.misses,
        f"{r.cpu['loop']:.1%}",
        f"{r.cpu['daemon']:.1%}",
        f"{r.cpu['sender']:.1%}",
        f"{r.cpu['process']:.1%}",
        f"{r.autonomous:.0%}/{r.driving:.0%}",
        f"{len(gen2)} / {worst_gc * 1e3:.1f}",
        f"{r.load[0]:.1f}-{r.load[1]:.1f} / {r.pressure:.0f}%",
    ]


HEADER = [
    "rate",
    "policies",
    "ticks",
    "compute p50 µs",
    "p99",
    "max",
    "p50 of policy-step ticks",
    "input age p50 ms",
    "p99",
    "max",
    "misses",
    "CPU loop",
    "daemon",
    "sender",
    "process",
    "autonomous/enabled",
    "GC gen2 / max pause ms",
    "load avg / CPU pressure",
]


def report(title: str, results: Sequence[Result]) -> None:
    """Print one table and its verdicts against the targets."""
    print_table(title, HEADER, [_row(r) for r in results])
    slow = sorted({r.v_max for r in results if r.v_max != 0.6})
    if slow:
        print(f"  20 Hz rows: envelope.v_max {slow[0]} m/s (the stopping budget at 50 ms ticks)")
    for r in results:
        name = f"{r.case.rate_hz} Hz / {r.case.policies}"
        if r.stops:
            held = ", ".join(f"{why} {n}" for why, n in r.stops.most_common())
            print(f"  {name}: held ticks in the window: {held}")
        for note in r.notes:
            print(f"  {name}: {note}")
    for r in results:
        if r.case.rate_hz == 50 and r.case.policies == 50:
            p99 = float(np.percentile(r.compute, 99)) if len(r.compute) else math.inf
            print(
                f"  compute p99 <= {TARGET_P99 * 1e3:g} ms with 50 policies at 50 Hz: "
                f"{p99 * 1e3:.3f} ms  {'yes' if p99 <= TARGET_P99 else 'NO'}"
            )
    at_50 = [r for r in results if r.case.rate_hz == 50]
    if at_50:
        worst = max(at_50, key=lambda r: r.cpu["daemon"])
        cpu = worst.cpu["daemon"]
        print(
            f"  CPU <= {TARGET_CPU:.0%} of one core at 50 Hz (daemon = loop + reader; worst "
            f"of {len(at_50)}, {worst.case.policies} policies): {cpu:.1%}  "
            f"{'yes' if cpu <= TARGET_CPU else 'NO'}"
        )


# --------------------------------------------------------------------------- replay


def replay(r: Result) -> list[object]:
    """``Controller.tick`` alone over a recorded run's inputs (one thread, no bus, no GC).

    A fresh controller (as the daemon builds it: same config, limits, set, latch at
    start) is fed every recorded input in order, so it decides exactly what the live
    loop decided; only the ticks of the measured window are timed.
    """
    loaded = load_config(r.config_path)
    config = loaded.config
    limits = load_limits(loaded.path(config.limits))
    timing = replace(derive_timing(Codec(), config), command=1.0 / r.case.rate_hz)
    set_path = loaded.path(config.pareto_set or "")
    set_file = load_set_file(set_path)
    runner = build_runner(set_file.pset, set_file.sha256, config, limits, timing)
    controller = Controller(config, timing, limits, runner, latched=True)
    times, stepped, driving = [], [], []
    start, end = r.window
    gc.disable()
    try:
        for inp in r.inputs:
            t0 = time.perf_counter()
            d = controller.tick(inp)
            dt = time.perf_counter() - t0
            if start <= inp.now <= end:
                times.append(dt)
                stepped.append(d.policy_stepped)
                driving.append(d.command.drive_enable)
    finally:
        gc.enable()
    t, s = np.array(times), np.array(stepped, dtype=bool)
    return [
        f"{r.case.rate_hz} Hz",
        r.case.policies,
        len(t),
        _us(t, 50),
        _us(t, 99),
        _us(t, None),
        _us(t[s], 50),
        _us(t[~s], 50),
        f"{np.mean(driving):.0%}" if driving else "-",
        f"{os.getloadavg()[0]:.1f} / {cpu_pressure():.0f}%",
    ]


REPLAY_HEADER = [
    "rate",
    "policies",
    "ticks",
    "tick p50 µs",
    "p99",
    "max",
    "p50 with policy step",
    "p50 without",
    "driving",
    "load avg / CPU pressure",
]


# --------------------------------------------------------------------------- collector


def full_collections(work: Path, repeats: int = 5) -> list[list[object]]:
    """Time ``gc.collect()`` with a daemon built, as is and after ``gc.freeze()``."""
    shipped = read_set(shipped_set_path())
    path = write_case_config(
        work / "gc", policy_set(shipped, 50), v_max=None, profile_hold=Script().profile_hold
    )
    rows: list[list[object]] = []
    with (
        can.Bus(interface="virtual", channel=f"bench-gc-{uuid.uuid4().hex[:8]}") as bus,
        Daemon(load_config(path), bus=bus),
    ):
        for label, freeze in (("as is", False), ("after gc.freeze()", True)):
            if freeze:
                gc.freeze()
            try:
                times = []
                for _ in range(repeats):
                    t0 = time.perf_counter()
                    gc.collect()
                    times.append(time.perf_counter() - t0)
                tracked = len(gc.get_objects())
            finally:
                if freeze:
                    gc.unfreeze()
            rows.append(
                [label, f"{tracked:,}", f"{np.median(times) * 1e3:.1f}", f"{max(times) * 1e3:.1f}"]
            )
    return rows


# --------------------------------------------------------------------------- main


def main(
    smoke: bool = False,
    senders: Sequence[str] = ("frames", "hil"),
    only: Sequence[tuple[int, int]] = (),
    seconds: float | None = None,
) -> None:
    """Run the cases (``--smoke``: 50 policies at 50 Hz, short windows, one attempt).

    Args:
        smoke: The quick pass for CI.
        senders: ``frames`` and / or ``hil``.
        only: (rate in Hz, policies) of the cases to run (empty: all).
        seconds: Length of each window (default 15 s, 0.5 s in smoke runs).
    """
    window_s = seconds if seconds is not None else (0.5 if smoke else 15.0)
    script = SMOKE_SCRIPT if smoke else Script()
    logging.getLogger("paretochair.daemon.latch").setLevel(logging.ERROR)  # "first start"

    def chosen(cases: Sequence[Case]) -> list[Case]:
        return [c for c in cases if not only or (c.rate_hz, c.policies) in only]

    with tempfile.TemporaryDirectory(prefix="bench-daemon-") as tmp:
        work = Path(tmp)

        def run(cases: Sequence[Case], *, record: bool = False) -> list[Result]:
            return [
                measure(
                    c,
                    work,
                    seconds=window_s,
                    script=script,
                    record=record,
                    attempts=1 if smoke else MAX_ATTEMPTS,
                )
                for c in chosen(cases)
            ]

        window = f"{window_s:g} s per row once autonomous; CPU: share of one core"
        if "frames" in senders:
            if smoke:
                frames = run([Case("frames", 50, 50)], record=True)
                recorded = frames
            else:
                frames = run([Case("frames", hz, n) for hz in RATES_HZ for n in POLICY_COUNTS])
                recorded = run([Case("frames", 50, n) for n in POLICY_COUNTS], record=True)
            report(f"Control tick, sender = frames ({window})", frames)
            print_table(
                "Controller.tick alone: the same ticks replayed in one thread (no bus, no "
                "other threads, GC off), sender = frames",
                REPLAY_HEADER,
                [replay(r) for r in recorded],
            )
        if "hil" in senders:
            cases = [Case("hil", 50, n) for n in ((50,) if smoke else POLICY_COUNTS)]
            report(f"Control tick, sender = hil, in-process HIL node ({window})", run(cases))
        print_table(
            "A full garbage collection (gc.collect()) in this process, which has built daemons: "
            "every thread stands still meanwhile",
            ["heap", "objects it traverses", "median ms", "max ms"],
            full_collections(work, 2 if smoke else 5),
        )


def _case(text: str) -> tuple[int, int]:
    rate, _, policies = text.partition("/")
    try:
        return int(rate), int(policies)
    except ValueError as err:
        wanted = f"expected RATE/POLICIES, e.g. 50/50, got {text!r}"
        raise argparse.ArgumentTypeError(wanted) from err


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--smoke", action="store_true", help="one short case per sender, for CI")
    ap.add_argument("--sender", choices=("frames", "hil", "both"), default="both")
    ap.add_argument(
        "--only", type=_case, action="append", default=[], help="RATE/POLICIES, e.g. 50/50"
    )
    ap.add_argument("--seconds", type=float, default=None, help="window per case, s")
    args = ap.parse_args()
    senders = ("frames", "hil") if args.sender == "both" else (args.sender,)
    main(args.smoke, senders, args.only, args.seconds)
