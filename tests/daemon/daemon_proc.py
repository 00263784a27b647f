"""The real daemon as a process: ``paretochair run --sim shuttle-run --sim-speed 1``.

:func:`daemon_process` writes a config (the shipped set, the shuttle-run chair, the test's
extra settings), starts ``python -m paretochair.daemon run --config F --sim shuttle-run
--sim-speed 1 --zenoh-listen tcp/127.0.0.1:PORT --chair-id c42`` on a free port (the
config's Zenoh settings keep multicast and gossip scouting off), and yields once its audit
log says the Zenoh session is open and READY went out. :class:`NotifySocket` is the
systemd side of the notify protocol: a real AF_UNIX datagram socket whose path the daemon
gets as ``$NOTIFY_SOCKET``.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import can

from paretochair.daemon.audit import AuditRecord, read_audit
from paretochair.drivers.codec import Codec
from paretochair.drivers.messages import SimClock, VelocityCommand
from paretochair.sim.world import load_world

from .rig import chair_of, write_config
from .zenoh_helpers import CHAIR, ROOT, free_port, loopback

#: Seconds a daemon gets to start (imports, the set, the simulated world) on a busy CI.
START_TIMEOUT = 90.0


@dataclass
class Datagram:
    """One sd_notify message as the service manager received it."""

    received: float
    """``time.time()`` when it arrived."""
    fields: dict[str, str]
    """Its ``KEY=value`` lines."""


class NotifySocket:
    """A bound AF_UNIX datagram socket standing in for systemd; a thread collects."""

    def __init__(self) -> None:
        # AF_UNIX paths are limited to 108 bytes: pytest's tmp_path may be longer.
        self._dir = tempfile.TemporaryDirectory(prefix="pcn-")
        self.path = str(Path(self._dir.name) / "notify")
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(self.path)
        self._sock.settimeout(0.2)
        self.messages: list[Datagram] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            lines = data.decode().split("\n")
            fields = dict(line.split("=", 1) for line in lines if "=" in line)
            self.messages.append(Datagram(time.time(), fields))

    def with_key(self, name: str, value: str | None = None) -> list[Datagram]:
        """The messages that carry ``name`` (with ``value``, if given)."""
        return [
            m
            for m in list(self.messages)
            if name in m.fields and (value is None or m.fields[name] == value)
        ]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self._sock.close()
        self._dir.cleanup()


@dataclass
class DaemonProcess:
    """A running daemon process and what it writes."""

    proc: subprocess.Popen[str]
    endpoint: str
    config: Path
    directory: Path
    notify: NotifySocket | None
    frames: Path | None
    output: list[str] = field(default_factory=list)

    @property
    def audit_path(self) -> Path:
        return self.directory / "state" / "audit.jsonl"

    def audit(self) -> list[AuditRecord]:
        """Every record of its audit log so far."""
        if not self.audit_path.exists():
            return []
        return read_audit(self.audit_path).records

    def events(self, name: str, **fields: Any) -> list[AuditRecord]:
        """The audit records of event ``name`` whose fields include ``fields``."""
        return [
            r
            for r in self.audit()
            if r.event == name and all(r.fields.get(k) == v for k, v in fields.items())
        ]

    def wait_audit(
        self, predicate: Callable[[AuditRecord], bool], timeout: float = 30.0
    ) -> AuditRecord:
        """The first audit record that satisfies ``predicate`` (polling the file)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for record in self.audit():
                if predicate(record):
                    return record
            if self.proc.poll() is not None:
                raise RuntimeError(f"the daemon exited ({self.proc.returncode}): {self.text()}")
            time.sleep(0.05)
        raise TimeoutError("no such audit record")

    def stop(self, sig: signal.Signals = signal.SIGTERM, timeout: float = 60.0) -> int:
        """Send ``sig`` and wait for the exit code."""
        self.proc.send_signal(sig)
        return self.wait(timeout)

    def wait(self, timeout: float = 60.0) -> int:
        """Wait for the process (its output is collected by a thread)."""
        code = self.proc.wait(timeout)
        self._reader.join(10)
        return code

    def text(self) -> str:
        """What it printed (stdout and stderr) so far."""
        return "".join(self.output)

    _reader: threading.Thread = field(init=False)


def _collect(proc: subprocess.Popen[str], out: list[str]) -> None:
    assert proc.stdout is not None
    for line in proc.stdout:
        out.append(line)


@contextlib.contextmanager
def daemon_process(
    directory: Path,
    *,
    args: tuple[str, ...] = (),
    notify: bool = False,
    watchdog_usec: int | None = None,
    frames: bool = False,
    listen: str | None = None,
    wait_ready: bool = True,
    **config: Any,
) -> Iterator[DaemonProcess]:
    """Start the daemon over the simulated shuttle-run chair at real time (see the module
    docstring); stop it (SIGKILL if it still runs) on the way out.

    Args:
        directory: Where the config, its limits, the state directory and the logs go.
        args: More ``paretochair run`` arguments (``--joystick drive-to-goal``, ...).
        notify: Give it a :class:`NotifySocket` as ``$NOTIFY_SOCKET``.
        watchdog_usec: ``$WATCHDOG_USEC`` (with ``notify``).
        frames: Log every frame on the simulated bus (``--sim-log``).
        listen: The ``--zenoh-listen`` endpoint (default: a free loopback port).
        wait_ready: Wait until the Zenoh session is open and READY was sent.
        config: More config keys (``zenoh``, ``limits``, ...), as for ``rig.write_config``.
    """
    endpoint = listen or loopback(free_port())
    path = write_config(directory, chair=chair_of(load_world("shuttle-run")), **config)
    sock = NotifySocket() if notify else None
    env = {k: v for k, v in os.environ.items() if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC")}
    env["PYTHONUNBUFFERED"] = "1"
    if sock is not None:
        env["NOTIFY_SOCKET"] = sock.path
        if watchdog_usec is not None:
            env["WATCHDOG_USEC"] = str(watchdog_usec)
    frame_log = directory / "frames.blf" if frames else None
    cmd = [
        sys.executable,
        "-m",
        "paretochair.daemon",
        "run",
        "--config",
        str(path),
        "--sim",
        "shuttle-run",
        "--sim-speed",
        "1",
        "--zenoh-listen",
        endpoint,
        "--chair-id",
        CHAIR,
        *(["--sim-log", str(frame_log)] if frame_log is not None else []),
        *args,
    ]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    daemon = DaemonProcess(proc, endpoint, path, directory, sock, frame_log)
    daemon._reader = threading.Thread(target=_collect, args=(proc, daemon.output), daemon=True)
    daemon._reader.start()
    try:
        if wait_ready:
            daemon.wait_audit(lambda r: r.event == "zenoh", START_TIMEOUT)
            daemon.wait_audit(lambda r: r.event == "ready", START_TIMEOUT)
        yield daemon
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
        daemon._reader.join(10)
        if sock is not None:
            sock.close()


# --------------------------------------------------------------------------- frame log


@dataclass(frozen=True)
class CommandTiming:
    """The velocity commands as the simulated chair received them (from ``--sim-log``)."""

    commands: int
    """Command frames received."""
    ticks: int
    """Command ticks the simulated clock passed (one per 20 ms)."""
    lateness: list[float]
    """Per tick, wall seconds from the clock frame that made it due to its command frame
    (a tick whose command never came is left out and counted in ``missing``)."""
    missing: int
    """Ticks whose command never came before the next tick was due."""
    max_gap: float
    """Longest wall time between two command frames, s."""


def decoded(path: Path, message: str) -> list[tuple[float, Any]]:
    """Every frame of ``message`` in a frame log, decoded: ``(wall time, value)``."""
    codec = Codec()
    spec = codec.protocol.messages[message]
    out = []
    with can.LogReader(str(path)) as reader:
        for msg in reader:
            if msg.arbitration_id == spec.frame_id:
                raw = codec.protocol.decode_raw(spec, bytes(msg.data))
                out.append((msg.timestamp, codec.bindings[message].decode(raw)))
    return out


def command_timing(
    path: Path, since: float = -float("inf"), until: float = float("inf")
) -> CommandTiming:
    """Read the frame log: for every command tick due in ``[since, until)`` (wall clock,
    ``time.time()``), how late its command frame reached the chair.

    The HIL node logs the ``SimClock`` frames it sends and the commands it receives, each
    stamped with the wall clock; a tick is due when the clock frame carrying its time
    goes out (the daemon ticks on it).
    """
    codec = Codec()
    clock = codec.protocol.messages[SimClock.MESSAGE]
    command_id = codec.protocol.messages[VelocityCommand.MESSAGE].frame_id
    period = 0.02
    due_at: dict[int, float] = {}  # tick number -> wall time its clock frame went out
    arrivals: list[float] = []
    with can.LogReader(str(path)) as reader:
        for msg in reader:
            if msg.arbitration_id == clock.frame_id:
                raw = codec.protocol.decode_raw(clock, bytes(msg.data))
                k = round(codec.bindings[SimClock.MESSAGE].decode(raw).time / period, 6)
                if k == int(k):
                    due_at.setdefault(int(k), msg.timestamp)
            elif msg.arbitration_id == command_id:
                arrivals.append(msg.timestamp)
    arrivals.sort()
    ticks = sorted(k for k, t in due_at.items() if since <= t < until)
    lateness: list[float] = []
    missing = 0
    i = 0
    for k in ticks:
        due = due_at[k]
        nxt = due_at.get(k + 1, float("inf"))
        while i < len(arrivals) and arrivals[i] < due:
            i += 1
        if i < len(arrivals) and arrivals[i] < nxt:
            lateness.append(arrivals[i] - due)
            i += 1
        else:
            missing += 1
    inside = [t for t in arrivals if since <= t < until]
    gaps = [b - a for a, b in itertools.pairwise(inside)]
    return CommandTiming(len(inside), len(ticks), lateness, missing, max(gaps, default=0.0))


# --------------------------------------------------------------------------- the flood

#: The preference in force before the flood, and the last valid one sent after it.
BEFORE = {"laps": 0.25, "power_per_lap": 0.75}
FINAL = {"laps": 0.9, "power_per_lap": 0.1}
#: Lateness beyond which a command counts as a deadline miss (the config's loop.deadline).
DEADLINE = 0.005


@dataclass(frozen=True)
class FloodFigures:
    """What a flood against the real daemon did."""

    offered: int
    """Messages the flooding process put."""
    seconds: float
    """How long it flooded, s."""
    reached_python: int
    """Messages Zenoh let through to the daemon's link (downsampling, size limit)."""
    shed: int
    """Of those, dropped by the link's mailbox (``status.shed``)."""
    refused: int
    """Refused with a reason (``status.rejected``)."""
    reached_port: int
    """Handed to the control port (preference requests in the audit log)."""
    max_port_call: float
    """Longest call of the daemon's Zenoh link into the control port, s (its audit log)."""
    final: dict[str, Any]
    """The status showing the last valid preference in force."""
    daemon_misses: int
    """The daemon's own ``deadline_misses`` counter: increase over the flood."""
    ticks: int
    """Its ``ticks`` counter: increase over the flood."""
    timing: CommandTiming
    """The command frames as the simulated chair received them, during the flood."""
    idle: CommandTiming | None
    """The same over the idle ``baseline`` seconds before it (None: none asked for)."""
    output: str
    """What the daemon printed (its simulator summary at the end)."""

    @property
    def late(self) -> int:
        """Flood ticks whose command reached the chair over :data:`DEADLINE` late, or never."""
        return late(self.timing)


def late(timing: CommandTiming) -> int:
    """Ticks whose command reached the chair more than :data:`DEADLINE` late, or never."""
    return sum(x > DEADLINE for x in timing.lateness) + timing.missing


def flood_the_daemon(
    directory: Path, *, rate: float, seconds: float, baseline: float = 0.0
) -> FloodFigures:
    """Start a daemon, set :data:`BEFORE`, wait ``baseline`` seconds (the idle reference),
    flood ``preference/mallory`` from another process (refused payloads of every class
    mixed with valid ones, :mod:`.zenoh_flood`), then send :data:`FINAL`; stop the daemon
    and read its status, audit log and frame log."""
    import json  # noqa: PLC0415

    import zenoh  # noqa: PLC0415

    from .zenoh_helpers import StatusCollector, plain_config, run_module  # noqa: PLC0415

    with (
        daemon_process(directory, frames=True) as daemon,
        zenoh.open(plain_config(daemon.endpoint)) as app,
    ):
        statuses = StatusCollector(app)
        app.put(
            f"paretochair/{CHAIR}/preference/bob",
            json.dumps({"target": BEFORE, "request_id": "before"}),
        )
        before = statuses.wait_for(lambda s: s["target"] == BEFORE, timeout=30)
        idle_from = time.time()
        time.sleep(baseline)
        idle_until = time.time()
        offset = time.time() - time.monotonic()  # CLOCK_MONOTONIC is the same in every process
        done = run_module(
            "tests.daemon.zenoh_flood",
            "--connect", daemon.endpoint, "--chair", CHAIR, "--user", "mallory",
            "--rate", str(rate), "--seconds", str(seconds), "--valid",
            "--final", json.dumps({"target": FINAL, "request_id": "final"}),
            timeout=seconds + 120,
        )  # fmt: skip
        if done.returncode != 0:
            raise RuntimeError(f"the flood failed: {done.stderr}")
        flood = json.loads(done.stdout.strip().splitlines()[-1])
        final = statuses.wait_for(
            lambda s: (
                s["target"] == FINAL and (s["last_request"] or {}).get("request_id") == "final"
            ),
            timeout=30,
        )
        time.sleep(0.5)  # the last shed counts reach the status
        statuses.drain()
        last = statuses.next()
        if daemon.stop(signal.SIGTERM) != 0:
            raise RuntimeError(f"the daemon did not exit cleanly: {daemon.text()}")
    assert daemon.frames is not None
    (exit_,) = daemon.events("exit")
    link = exit_.fields["zenoh_link"]
    if not isinstance(link, dict):
        raise RuntimeError(f"the exit record has no Zenoh link counters: {exit_.fields}")
    requests = [r for r in daemon.events("preference_request") if r.fields["user"] == "mallory"]
    shed, refused = last["shed"] - before["shed"], last["rejected"] - before["rejected"]
    return FloodFigures(
        offered=int(flood["offered"]),
        seconds=float(flood["seconds"]),
        reached_python=shed + refused + len(requests),
        shed=shed,
        refused=refused,
        reached_port=len(requests),
        max_port_call=float(cast(float, link["max_port_call"])),
        final=final,
        daemon_misses=final["deadline_misses"] - before["deadline_misses"],
        ticks=final["ticks"] - before["ticks"],
        timing=command_timing(daemon.frames, flood["start"] + offset, flood["end"] + offset),
        idle=command_timing(daemon.frames, idle_from, idle_until) if baseline > 0 else None,
        output=daemon.text(),
    )
