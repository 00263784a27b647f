"""The whole system on a real SocketCAN bus as separate processes (issue #14): the harness.

One :class:`System` per test module: can-utils' ``candump -L`` records the bus, then the
simulated chair (``paretochair sim run --control-stdin``), the daemon (``paretochair run
--sim-clock``) and a caregiver (``paretochair caregiver script``) start as processes of
their own, exactly as on the chair. The test talks to each through its stdin / stdout
(the person at the chair and the faults through the simulator; preference changes
through the caregiver) and reads what happened from the recording only.

Time: every frame of the recording takes the simulated time of the ``SimClock`` frame
before it; candump's timestamps are the VM's wall clock and are never used. Wall clocks
appear only as bounds on how long the test waits.
"""

from __future__ import annotations

import functools
import json
import math
import os
import queue
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import IO, Any, cast

import cantools

from paretochair.daemon.audit import AuditRecord, read_audit
from paretochair.drivers.secoc import new_key_file, write_key_file
from paretochair.sim.world import load_world

from ..daemon.rig import chair_of, write_config
from ..daemon.zenoh_helpers import CHAIR, ROOT, free_port, loopback

WORLD = "shuttle-run"
DBC = Path(str(resources.files("paretochair.drivers").joinpath("chair.dbc")))
#: The authenticated profile's groups (one key file each).
GROUPS = ("estop_state", "estop_reset", "command")
#: can-utils error-frame flag in candump's identifiers.
CAN_ERR_FLAG = 0x2000_0000
#: Longest wall wait for anything a process should do at once (Python under TCG is slow).
WALL = 240.0
#: Longest wall wait for a Python process to start (imports take minutes under TCG).
START = 900.0
#: The sim's step, s.
STEP = 0.01

DATABASE = cantools.database.can.Database()
DATABASE.add_dbc_file(str(DBC))
IDS = {m.name: m.frame_id for m in DATABASE.messages}
CLOCK = DATABASE.get_message_by_name("SimClock")


def _decode(message: Any, data: bytes) -> dict[str, Any]:
    return dict(cast(dict[str, Any], message.decode(data, decode_choices=True)))


def need(tool: str) -> None:
    """Fail, naming the package, when a can-utils tool is missing (never a silent skip)."""
    for directory in os.environ.get("PATH", "").split(os.pathsep):
        if os.access(os.path.join(directory, tool), os.X_OK):
            return
    raise RuntimeError(
        f"{tool} not found: the tier needs Debian's can-utils (.ci/vcan installs it as root)"
    )


# --------------------------------------------------------------------------- recording


@dataclass(frozen=True)
class Frame:
    """One frame of the recording."""

    t: float
    """Simulated time: the value of the SimClock frame before it (-1 before the first)."""
    ident: int
    """Identifier (without flags)."""
    data: bytes
    """Payload."""
    error: bool = False
    """A SocketCAN error frame."""

    @property
    def name(self) -> str | None:
        """Its DBC message name (None: not in the DBC, or an error frame)."""
        if self.error:
            return None
        try:
            return str(DATABASE.get_message_by_frame_id(self.ident).name)
        except KeyError:
            return None

    def decode(self) -> dict[str, Any] | None:
        """Its signals, decoded by cantools with the DBC (None: unknown or wrong length)."""
        if self.error:
            return None
        try:
            message = DATABASE.get_message_by_frame_id(self.ident)
        except KeyError:
            return None
        if len(self.data) != message.length:
            return None
        return _decode(message, self.data)


class Recording:
    """``candump -L -d`` on the channel (data and error frames), parsed as it arrives."""

    def __init__(self, channel: str, path: Path) -> None:
        need("candump")
        self.path = path
        self.frames: list[Frame] = []
        self.drops = 0
        self.undecodable: list[str] = []
        self.clock = -1.0
        self._cond = threading.Condition()
        self._file = path.open("w")
        self.proc = subprocess.Popen(
            ["candump", "-L", "-d", f"{channel},0:0,#FFFFFFFF"],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
        )
        self._thread = threading.Thread(target=self._read, name="candump", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._file.write(line)
            self._parse(line.strip())
        self._file.close()

    def _parse(self, line: str) -> None:
        if line.startswith("DROPCOUNT"):
            # "... (total drops N)"
            self.drops = int(line.rsplit("total drops", 1)[1].strip(" )"))
            return
        parts = line.split()
        if len(parts) != 3 or not parts[0].startswith("("):
            self.undecodable.append(line)
            return
        ident_text, _, data_text = parts[2].partition("#")
        raw = int(ident_text, 16)
        error = len(ident_text) == 8 and bool(raw & CAN_ERR_FLAG)
        data = bytes.fromhex(data_text) if data_text and data_text[0] != "R" else b""
        ident = raw & 0x1FFF_FFFF
        with self._cond:
            if not error and ident == IDS["SimClock"] and len(data) == 8:
                self.clock = float(_decode(CLOCK, data)["time"])
            self.frames.append(Frame(self.clock, ident, data, error))
            self._cond.notify_all()

    def wait_until(self, t: float, speed: float) -> None:
        """Block until the simulated clock reaches ``t`` (bounded by the sim's pace)."""
        with self._cond:
            behind = max(0.0, t - self.clock)
            deadline = time.monotonic() + behind / speed * 3 + WALL
            while self.clock < t:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"simulated time {t:.2f} s not reached ({self.clock:.2f})")
                self._cond.wait(min(left, 1.0))

    def wait_for(self, predicate: Callable[[Frame], bool], start: float, timeout: float) -> Frame:
        """The first frame at or after simulated ``start`` satisfying ``predicate``."""
        deadline = time.monotonic() + timeout
        seen = 0
        while True:
            with self._cond:
                frames = self.frames
                for frame in frames[seen:]:
                    if frame.t >= start and predicate(frame):
                        return frame
                seen = len(frames)
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError("no such frame on the bus")
                self._cond.wait(min(left, 1.0))

    def between(self, t0: float, t1: float, name: str | None = None) -> list[Frame]:
        """The frames stamped in [t0, t1) (of message ``name``)."""
        ident = None if name is None else IDS[name]
        with self._cond:
            frames = list(self.frames)
        return [
            f
            for f in frames
            if t0 <= f.t < t1 and (ident is None or (f.ident == ident and not f.error))
        ]

    def signals(self, t0: float, t1: float, name: str) -> list[tuple[float, dict[str, Any]]]:
        """The decoded frames of ``name`` stamped in [t0, t1)."""
        out = []
        for frame in self.between(t0, t1, name):
            decoded = frame.decode()
            if decoded is not None:
                out.append((frame.t, decoded))
        return out

    def close(self) -> None:
        """Stop candump (SIGINT: it flushes) and wait for the reader."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self._thread.join(30)


# --------------------------------------------------------------------------- processes


class Process:
    """A project process; its stdout lines collected by a thread, stderr to a file."""

    def __init__(self, name: str, argv: Sequence[str], log_dir: Path, *, stdin: bool) -> None:
        self.name = name
        self.err_path = log_dir / f"{name}.stderr"
        self._err: IO[str] = self.err_path.open("w")
        self.proc = subprocess.Popen(
            list(argv),
            cwd=ROOT,
            stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=self._err,
            text=True,
            bufsize=1,
        )
        self.output: list[str] = []
        self._lines: queue.Queue[str | None] = queue.Queue()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._read, name=f"{name}-out", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.output.append(line.rstrip("\n"))
            self._lines.put(line.rstrip("\n"))
        self._lines.put(None)

    def expect(self, predicate: Callable[[str], bool], timeout: float = WALL) -> str:
        """The next stdout line satisfying ``predicate`` (fails with the stderr's tail)."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self._lines.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                raise TimeoutError(f"{self.name}: no such line; {self.stderr_tail()}") from None
            if line is None:
                self._lines.put(None)
                raise RuntimeError(f"{self.name} exited ({self.proc.wait()}): {self.stderr_tail()}")
            if predicate(line):
                return line

    def ask(self, line: str, timeout: float = WALL) -> str:
        """Write one action line; its answer (``ok ...``; an ``error`` answer fails)."""
        with self._lock:
            assert self.proc.stdin is not None
            self.proc.stdin.write(line + "\n")
            self.proc.stdin.flush()
            answer = self.expect(lambda s: s.startswith(("ok", "error")), timeout)
        if not answer.startswith("ok"):
            raise AssertionError(f"{self.name}: {line!r} answered {answer!r}")
        return answer.removeprefix("ok").strip()

    def stderr_tail(self, lines: int = 15) -> str:
        self._err.flush()
        return "\n".join(self.err_path.read_text().splitlines()[-lines:])

    def rss_kib(self) -> int:
        """Resident memory now, KiB (from /proc)."""
        for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
        raise RuntimeError(f"{self.name}: no VmRSS")

    def stop(self, sig: signal.Signals = signal.SIGTERM, timeout: float = WALL) -> int:
        """Send ``sig`` (if still running) and wait for the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait(30)
        self._thread.join(30)
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        self._err.close()
        return code


def paretochair(*args: str) -> list[str]:
    return [sys.executable, "-m", "paretochair.daemon", *args]


# --------------------------------------------------------------------------- calibration


#: The share of the pair's serialised speed the sim runs at. Apart, each has a core of its
#: own, but the daemon process does more than the in-process pair measured (real SocketCAN
#: frames through its reader, the authenticated profile's MACs, Zenoh) and shares the VM's
#: two cores with candump, this recorder and the caregiver. Measured under TCG on the CI
#: machine (issue #14): at 0.8 (0.41x real time) the 2-minute soak had 171 gaps of more than
#: three command periods, at 0.4 (0.25x) still 44, and the soak alone took 13 minutes.
HEADROOM = 0.4


@functools.cache
def calibrate() -> float:
    """The sim speed for this machine (at most real time).

    Runs the daemon and the simulated chair in this process as fast as both can go (the
    in-process ``max`` pacing waits for every tick) and measures the wall seconds one
    simulated second takes: the cost of both, serialised. Apart, they have a core each
    but share them with candump, this process's recorder and the caregiver, so the sim
    gets :data:`HEADROOM` of what the pair could do serialised, never more than real time.
    """
    from ..daemon.rig import close, rig  # noqa: PLC0415  (the in-process rig, only here)

    with tempfile.TemporaryDirectory(prefix="pc-cal-") as tmp:
        r = rig(Path(tmp))
        try:
            r.run(1.0)  # start-up: the first ticks, the receivers' resync
            t0 = time.perf_counter()
            r.run(3.0)
            per_sim_second = (time.perf_counter() - t0) / 2.0
        finally:
            close(r)
    return max(0.05, min(1.0, HEADROOM / per_sim_second))


# --------------------------------------------------------------------------- the system


@dataclass
class System:
    """The processes of one test module and what they share (see the module docstring)."""

    channel: str
    directory: Path
    speed: float
    auth: bool
    recording: Recording
    sim: Process
    daemon: Process | None = None
    caregiver: Process | None = None
    config: Path | None = None
    endpoint: str = ""
    daemons: int = 0
    key_files: tuple[Path, ...] = ()
    extra: list[Process] = field(default_factory=list)

    # ----- time

    @property
    def now(self) -> float:
        """The newest simulated time on the bus."""
        return self.recording.clock

    def until(self, t: float) -> None:
        """Wait until simulated time ``t``."""
        self.recording.wait_until(t, self.speed)

    def wait(self, seconds: float) -> float:
        """Let ``seconds`` of simulated time pass; the time then."""
        t = self.now + seconds
        self.until(t)
        return t

    # ----- the simulated chair

    def sim_status(self) -> dict[str, Any]:
        """The simulator's counters, taken between two of its steps."""
        return dict(json.loads(self.sim.ask("status").removeprefix("status").strip()))

    def fault(self, spec: str) -> str:
        """Inject a fault in the simulator now (spec times are simulated s)."""
        return self.sim.ask(f"fault {spec}")

    # ----- the daemon

    def write_config(self) -> Path:
        world = load_world(WORLD)
        extra: dict[str, Any] = {
            "bus": {"interface": "socketcan", "channel": self.channel},
            "chair_id": CHAIR,
        }
        if self.auth:
            extra["auth"] = {
                "key_files": [str(p) for p in self.key_files],
                "trip_file": "trip.json",
            }
        return write_config(self.directory / "daemon", chair=chair_of(world), **extra)

    def start_daemon(self) -> Process:
        """Start a daemon process; return once its first command frame is on the bus."""
        assert self.config is not None
        self.daemons += 1
        since = self.now
        self.daemon = Process(
            f"daemon-{self.daemons}",
            paretochair(
                "run", "--config", str(self.config), "--sim-clock",
                "--zenoh-listen", self.endpoint, "--chair-id", CHAIR,
            ),
            self.directory,
            stdin=False,
        )  # fmt: skip
        command = self.command_name
        began = time.monotonic()
        deadline = began + START
        while True:
            try:
                self.recording.wait_for(lambda f: f.name == command, since, 5.0)
                REPORT.started(self.daemon.name, time.monotonic() - began)
                return self.daemon
            except TimeoutError:
                if self.daemon.proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(
                        f"the daemon sent no command: {self.daemon.stderr_tail()}"
                    ) from None

    @property
    def command_name(self) -> str:
        return "VelocityCommandAuth" if self.auth else "VelocityCommand"

    def audit(self) -> list[AuditRecord]:
        path = self.directory / "daemon" / "state" / "audit.jsonl"
        return read_audit(path).records if path.exists() else []

    def start_caregiver(self) -> Process:
        self.caregiver = Process(
            "caregiver",
            paretochair(
                "caregiver", "script", "--chair", CHAIR, "--connect", self.endpoint,
                "--user", "caregiver", "--timeout", str(max(10.0, 5.0 / self.speed)),
            ),
            self.directory,
            stdin=True,
        )  # fmt: skip
        began = time.monotonic()
        self.caregiver.expect(lambda s: s == "ok ready", START)
        REPORT.started("caregiver", time.monotonic() - began)
        return self.caregiver

    def latest_status(self) -> dict[str, Any]:
        """The newest DaemonStatus frame's signals (after the newest daemon's start)."""
        frame = self.recording.wait_for(lambda f: f.name == "DaemonStatus", self.now, WALL)
        return frame.decode() or {}

    def to_autonomous(self) -> float:
        """The person at the chair: the reset key, then the profile button held until the
        mode is autonomous (manual -> shared -> autonomous); the simulated time then."""
        self.sim.ask("reset 0.3")
        self.wait(1.2)
        for _ in range(4):
            if str(self.latest_status().get("mode")) == "autonomous":
                return self.now
            self.sim.ask("profile 1.2")
            self.wait(2.0)
        raise AssertionError(f"not autonomous: {self.latest_status()}")

    # ----- reading the recording

    def commands(self, t0: float, t1: float) -> list[tuple[float, float, bool]]:
        """(t, v, drive_enable) of every command frame stamped in [t0, t1)."""
        return [
            (t, float(s["v"]), bool(s["drive_enable"]))
            for t, s in self.recording.signals(t0, t1, self.command_name)
        ]

    def odometry(self, t0: float, t1: float) -> list[tuple[float, float]]:
        return [(t, float(s["v"])) for t, s in self.recording.signals(t0, t1, "Odometry")]

    def status(self, t0: float, t1: float) -> list[tuple[float, dict[str, Any]]]:
        return self.recording.signals(t0, t1, "DaemonStatus")

    def driving(self, t0: float, t1: float, v_min: float = 0.05) -> bool:
        """The chair moved at least ``v_min`` at some time in [t0, t1) (odometry)."""
        return any(v >= v_min for _, v in self.odometry(t0, t1))

    def first_zero_command(self, after: float) -> float:
        """Simulated time of the first command at or after ``after`` that holds (v = 0)."""
        for t, v, enable in self.commands(after, math.inf):
            if v == 0.0 or not enable:
                return t
        raise AssertionError(f"no holding command after {after:.2f} s")

    def close(self) -> None:
        for proc in [*self.extra, self.caregiver, self.daemon, self.sim]:
            if proc is not None:
                proc.stop()
        self.recording.close()


def write_keys(directory: Path) -> tuple[Path, ...]:
    """A fresh key file (mode 0600) per group of the authenticated profile."""
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for group in GROUPS:
        path = directory / f"{group}.key.json"
        write_key_file(path, new_key_file(group))
        paths.append(path)
    return tuple(paths)


@dataclass
class Options:
    """What a module's system runs with."""

    auth: bool = True
    daemon: bool = True
    caregiver: bool = True


def start_system(channel: str, directory: Path, speed: float, options: Options) -> System:
    """candump, the sim, (the daemon, the caregiver): running, in that order."""
    need("cangen")
    directory.mkdir(parents=True, exist_ok=True)
    keys = write_keys(directory / "keys") if options.auth else ()
    recording = Recording(channel, directory / "candump.log")
    argv = paretochair(
        "sim", "run", "--world", WORLD, "--interface", "socketcan", "--channel", channel,
        "--speed", f"{speed:g}", "--control-stdin", "--enable-button", "--duration", "100000",
    )  # fmt: skip
    for key in keys:
        argv += ["--auth-key", str(key)]
    sim = Process("sim", argv, directory, stdin=True)
    system = System(channel, directory, speed, options.auth, recording, sim, key_files=keys)
    try:
        began = time.monotonic()
        sim.expect(lambda s: s.startswith("running "), START)
        REPORT.started("sim", time.monotonic() - began)
        recording.wait_until(0.1, speed)
        if options.daemon:
            system.endpoint = loopback(free_port())
            system.config = system.write_config()
            system.start_daemon()
            if options.caregiver:
                system.start_caregiver()
    except BaseException:
        system.close()
        raise
    return system


# --------------------------------------------------------------------------- the report


@dataclass
class TierReport:
    """What the tier measured, printed at its end (``conftest.pytest_terminal_summary``)."""

    faults: list[str] = field(default_factory=list)
    reactions: dict[str, list[float]] = field(default_factory=dict)
    frames: dict[str, Counter[str]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def fault(self, spec: str) -> None:
        self.faults.append(spec)

    def started(self, process: str, wall: float) -> None:
        self.notes.append(f"{process} process started in {wall:.0f} s wall")

    def reaction(self, what: str, seconds: float) -> None:
        self.reactions.setdefault(what, []).append(seconds)

    def lines(self) -> Iterator[str]:
        yield f"faults injected: {len(self.faults)}"
        for spec in self.faults:
            yield f"  {spec}"
        yield "reaction times (simulated ms): p50 / max (n)"
        for what, values in sorted(self.reactions.items()):
            yield (
                f"  {what}: {statistics.median(values) * 1e3:.0f} / {max(values) * 1e3:.0f}"
                f" ({len(values)})"
            )
        for what, counts in self.frames.items():
            yield f"frames, {what}: " + ", ".join(f"{k} {n}" for k, n in counts.items())
        yield from self.notes


REPORT = TierReport()
"""The tier's report (one per pytest session)."""
