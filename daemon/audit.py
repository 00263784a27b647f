"""The audit log: one JSON line per event, persistent, rotated by size, never in the way.

The daemon records every preference and mode request (who, from which session, accepted
or refused and why), every stop with its reason, every start and reload::

    log.record("preference", user="alice", origin="zenoh", request_id="r7",
               accepted=False, reason="target.power: unknown objective")

Each line is an :class:`AuditRecord`::

    {"seq": 12, "utc": "2026-12-15T04:11:00.123456Z", "t": 73.52, "event": "preference",
     "fields": {"user": "alice", "origin": "zenoh", "request_id": "r7", ...}}

``utc`` is the wall clock (for people), ``t`` the clock the log was given (the control
loop's: monotonic, or the simulated clock with ``--sim``), ``seq`` the line's number since
the log was opened (a gap means lines were lost).

Cost to the caller (:meth:`AuditLog.record`): the fields are serialised to JSON in the
caller's thread (so later changes to a mutable value cannot race the writer) and put on a
bounded :class:`queue.SimpleQueue` (C code: no Python-level lock, so a caller — the
control loop — never waits for another caller or the writer that was descheduled while
holding one); a writer thread does every disk operation. When the queue
is full the event is dropped and counted (:attr:`AuditLog.dropped`), and the writer then
records an ``audit.dropped`` line with the count, so a loss is visible in the log itself.
``record`` never raises.

Durability: each line is written with one ``write(2)`` on an ``O_APPEND`` descriptor (no
user-space buffer), so a killed daemon loses only what was still queued; the file is
``fsync``'d at most :data:`FSYNC_INTERVAL` seconds after a write, at every rotation and at
close, so a power cut loses at most about one second of lines. A line cut short (power
cut, full disk) is detected when the log is reopened: the writer ends it with a newline
and records ``audit.torn_tail``; :func:`read_audit` reports such lines instead of failing.

Rotation: before a line would make the file larger than ``max_bytes``, ``audit.jsonl``
becomes ``audit.jsonl.1``, ``.1`` becomes ``.2``, ... and the oldest beyond ``backups``
is deleted, as logrotate names them.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import Any

from pydantic import BaseModel, Field, JsonValue

from ..policies.schema import StrictModel, validate_json
from .errors import DaemonError

#: Seconds after a write at most before the file is fsync'd.
FSYNC_INTERVAL = 1.0
#: Default size limit of one file (bytes) and number of rotated files kept.
MAX_BYTES = 4 * 1024 * 1024
BACKUPS = 5
#: Default capacity of the queue between callers and the writer thread (events).
QUEUE_SIZE = 4096


class AuditError(DaemonError, OSError):
    """The audit log cannot be opened (at start-up; later failures are only counted)."""


class AuditRecord(StrictModel):
    """One line of the audit log."""

    seq: int = Field(ge=0)
    """Line number since the log was opened (starts at 0 at every daemon start)."""
    utc: str
    """Wall-clock time, ISO 8601 UTC with microseconds (``...Z``)."""
    t: float | None
    """The log's clock (the control loop's monotonic or simulated time), seconds; None
    when that clock gave no finite value."""
    event: str = Field(min_length=1)
    """What happened: ``start``, ``reload``, ``preference``, ``mode``, ``stop``, ..., or
    the log's own ``audit.open``, ``audit.dropped``, ``audit.torn_tail``."""
    fields: dict[str, JsonValue]
    """The event's details, as the caller gave them."""


@dataclass(frozen=True)
class _Event:
    utc: float
    t: float | None
    event: str
    fields: str  # already JSON


@dataclass(frozen=True)
class _Flush:
    done: threading.Event


_STOP = object()


class AuditLog:
    """An append-only JSON-lines audit log with a writer thread (a context manager).

    Args:
        path: The log file (its directory is created). Rotated files sit beside it.
        max_bytes: Rotate before a file would exceed this size.
        backups: Rotated files kept (``path.1`` ... ``path.N``); 0 keeps none.
        queue_size: Events that may wait for the writer before new ones are dropped.
        clock: The time written as ``t`` (default :func:`time.monotonic`).
        fsync_interval: Seconds after a write at most before an ``fsync``.

    Raises:
        AuditError: the file cannot be created or opened for appending.
        ValueError: a size, count or interval is out of range.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        max_bytes: int = MAX_BYTES,
        backups: int = BACKUPS,
        queue_size: int = QUEUE_SIZE,
        clock: Callable[[], float] = time.monotonic,
        fsync_interval: float = FSYNC_INTERVAL,
    ) -> None:
        if max_bytes < 1024:
            raise ValueError(f"audit max_bytes must be >= 1024, got {max_bytes}")
        if backups < 0:
            raise ValueError(f"audit backups must be >= 0, got {backups}")
        if queue_size < 1:
            raise ValueError(f"audit queue_size must be >= 1, got {queue_size}")
        if not fsync_interval >= 0:
            raise ValueError(f"audit fsync_interval must be >= 0 s, got {fsync_interval}")
        self.path = Path(path)
        self._max_bytes = max_bytes
        self._backups = backups
        self._clock = clock
        self._fsync_interval = fsync_interval
        self._queue: queue.SimpleQueue[object] = queue.SimpleQueue()
        self._queue_size = queue_size
        # Losses seen by callers (None: queue full or log closed; else the error), folded
        # into the counters by the writer: callers share no lock with anyone.
        self._losses: deque[str | None] = deque()
        self._lock = threading.Lock()  # the writer's counters against close()
        self._closed = False
        self._fd = -1
        self._size = 0
        self._seq = 0
        self._unsynced = False
        self._dropped_reported = 0
        self._dropped = 0
        self.written = 0
        """Lines written (including the log's own)."""
        self._errors = 0
        self.last_error: str | None = None
        """The most recent disk error, or None."""
        torn = self._open()  # at start-up, in the caller: a bad path is an error now
        self._thread = threading.Thread(target=self._run, name="paretochair-audit", daemon=True)
        self._thread.start()
        self.record("audit.open", path=str(self.path), torn_tail=torn > 0)
        if torn:
            self.record("audit.torn_tail", bytes=torn, file=str(self.path))

    @property
    def dropped(self) -> int:
        """Events lost: the queue was full, the log was closed, or the disk refused them."""
        return self._dropped + len(self._losses)

    @property
    def errors(self) -> int:
        """Errors met: the disk's (each loses at most the line being written) and events
        that could not be encoded."""
        return self._errors + sum(1 for loss in list(self._losses) if loss is not None)

    # ----------------------------------------------------------------- callers

    def record(self, event: str, /, **fields: Any) -> bool:
        """Queue one event; never blocks on the disk and never raises.

        Args:
            event: What happened (``preference``, ``mode``, ``stop``, ``start``, ...).
            **fields: Its details; JSON values, or anything with a sensible ``str``
                (pydantic models are dumped; NaN and infinities become strings).

        Returns:
            True when queued; False when dropped (queue full or log closed), counted in
            :attr:`dropped`.
        """
        try:
            item = _Event(time.time(), self._now(), str(event), _encode(fields))
            # The bound is checked before the put: callers racing each other may overshoot
            # it by one each.
            if self._closed or self._queue.qsize() >= self._queue_size:
                raise queue.Full
            self._queue.put(item)  # never waits: SimpleQueue is unbounded
        except queue.Full:
            self._losses.append(None)
            return False
        except Exception as err:  # a clock or a field that fails: the caller must not
            self._losses.append(f"record({event!r}): {type(err).__name__}: {err}")
            return False
        return True

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait until everything recorded so far is written and fsync'd.

        Not for the control loop (it waits); for reloads, shutdown and tests.

        Returns:
            True when done within ``timeout`` seconds.
        """
        if self._closed:
            return False
        done = threading.Event()
        self._queue.put(_Flush(done))
        return done.wait(timeout)

    def close(self, timeout: float = 5.0) -> None:
        """Write what is queued, fsync, close the file and stop the writer. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        # A writer stuck on the disk: the join times out and the (daemon) thread dies with
        # the process.
        self._queue.put(_STOP)
        self._thread.join(timeout)
        late = 0  # recorded while closing, behind the stop mark: lost, so counted
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            late += isinstance(item, _Event)
        with self._lock:
            self._fold_losses()
            self._dropped += late

    def __enter__(self) -> AuditLog:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _now(self) -> float | None:
        try:
            t = float(self._clock())
        except Exception:  # a broken clock must not lose the event
            return None
        return t if math.isfinite(t) else None

    # ----------------------------------------------------------------- writer

    def _run(self) -> None:
        while True:
            try:
                item = self._queue.get(timeout=self._fsync_interval if self._unsynced else None)
            except queue.Empty:
                self._sync()
                continue
            if item is _STOP:
                self._report_dropped()
                self._sync()
                self._close_fd()
                return
            if isinstance(item, _Flush):
                self._report_dropped()
                self._sync()
                item.done.set()
                continue
            if isinstance(item, _Event):
                self._report_dropped()
                self._write(item)

    def _fold_losses(self) -> None:
        """Move the callers' losses into the counters (the writer; close, after it)."""
        while self._losses:
            loss = self._losses.popleft()
            self._dropped += 1
            if loss is not None:
                self._errors += 1
                self.last_error = loss

    def _report_dropped(self) -> None:
        with self._lock:
            self._fold_losses()
            lost = self._dropped - self._dropped_reported
            self._dropped_reported = self._dropped
        if lost > 0:
            self._write(_Event(time.time(), self._now(), "audit.dropped", _encode({"count": lost})))

    def _write(self, item: _Event) -> None:
        line = (
            f'{{"seq": {self._seq}, "utc": "{_utc(item.utc)}", "t": {_number(item.t)}, '
            f'"event": {json.dumps(item.event)}, "fields": {item.fields}}}\n'
        ).encode()
        try:
            if self._fd < 0:
                self._open()
            if self._size > 0 and self._size + len(line) > self._max_bytes:
                self._rotate()
            _write_all(self._fd, line)
        except OSError as err:
            self._close_fd()  # reopened for the next line
            with self._lock:
                self._errors += 1
                self._dropped += 1
                self._dropped_reported += 1  # lost to the disk, not to the queue
                self.last_error = f"{self.path}: {type(err).__name__}: {err}"
            return
        self._seq += 1
        self._size += len(line)
        self._unsynced = True
        self.written += 1

    def _open(self) -> int:
        """Open (or create) the file for appending; return the length of a torn tail."""
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC, 0o640)
        except OSError as err:
            raise AuditError(f"audit log {self.path}: cannot open: {err}") from err
        torn = 0
        try:
            size = os.fstat(fd).st_size
            if size > 0:
                torn = _torn_tail_length(self.path, size)
                if torn:
                    os.write(fd, b"\n")  # the next record starts on its own line
                    size += 1
        except OSError as err:
            os.close(fd)
            raise AuditError(f"audit log {self.path}: cannot check its end: {err}") from err
        self._fd, self._size = fd, size
        return torn

    def _rotate(self) -> None:
        self._sync()
        self._close_fd()
        if self._backups == 0:
            self.path.unlink(missing_ok=True)
        else:
            for i in range(self._backups - 1, 0, -1):
                older = self._rotated(i)
                if older.exists():
                    older.replace(self._rotated(i + 1))
            self.path.replace(self._rotated(1))
        _fsync_dir(self.path.parent)
        self._open()

    def _rotated(self, i: int) -> Path:
        return self.path.with_name(f"{self.path.name}.{i}")

    def _sync(self) -> None:
        if self._fd >= 0 and self._unsynced:
            try:
                os.fsync(self._fd)
            except OSError as err:
                with self._lock:
                    self._errors += 1
                    self.last_error = f"{self.path}: fsync: {err}"
        self._unsynced = False

    def _close_fd(self) -> None:
        if self._fd >= 0:
            with contextlib.suppress(OSError):
                os.close(self._fd)
            self._fd = -1


# --------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class BadLine:
    """A line of an audit file that is not a complete record."""

    file: Path
    """The file it is in."""
    line: int
    """Its line number (1-based)."""
    text: str
    """The line (up to 200 characters)."""
    reason: str
    """What is wrong with it."""
    torn: bool
    """It is the file's last line and has no newline: the writer was cut off mid-line."""


@dataclass(frozen=True)
class AuditReading:
    """What :func:`read_audit` found."""

    records: list[AuditRecord]
    """Every complete record, oldest first (rotated files first)."""
    bad: list[BadLine]
    """Lines that are not valid records, with the reason."""

    @property
    def torn(self) -> list[BadLine]:
        """The bad lines that are a torn end of a file."""
        return [b for b in self.bad if b.torn]


def audit_files(path: str | os.PathLike[str]) -> list[Path]:
    """The log's files, oldest first: ``path.N``, ..., ``path.1``, ``path``."""
    base = Path(path)
    rotated = []
    for p in base.parent.glob(base.name + ".*"):
        suffix = p.name[len(base.name) + 1 :]
        if suffix.isdigit():
            rotated.append((int(suffix), p))
    out = [p for _, p in sorted(rotated, reverse=True)]
    if base.exists():
        out.append(base)
    return out


def read_audit(path: str | os.PathLike[str], *, rotated: bool = True) -> AuditReading:
    """Read an audit log (and, by default, its rotated files); never fails on a bad line.

    A torn last line (no newline) is reported in :attr:`AuditReading.torn`; it is also
    kept as a record when it happens to be complete JSON. Any other line that is not a
    valid :class:`AuditRecord` is reported in :attr:`AuditReading.bad` with the reason.

    Raises:
        AuditError: a file cannot be read.
    """
    records: list[AuditRecord] = []
    bad: list[BadLine] = []
    files = audit_files(path) if rotated else [Path(path)]
    for file in files:
        try:
            data = file.read_bytes()
        except OSError as err:
            raise AuditError(f"audit log {file}: cannot read: {err}") from err
        lines = data.split(b"\n")
        last_torn = lines[-1] != b""
        if not last_torn:
            lines.pop()  # the empty piece after the final newline
        for number, raw in enumerate(lines, start=1):
            torn = last_torn and number == len(lines)
            text = raw.decode("utf-8", "replace")
            try:
                record = validate_json(AuditRecord, raw, f"{file}:{number}", ValueError)
            except ValueError as err:
                reason = "torn: the last line has no newline" if torn else str(err)
                bad.append(BadLine(file, number, text[:200], reason, torn))
                continue
            records.append(record)
            if torn:
                bad.append(BadLine(file, number, text[:200], "the last line has no newline", True))
    return AuditReading(records, bad)


# --------------------------------------------------------------------------- helpers


def _encode(fields: dict[str, Any]) -> str:
    """The fields as compact JSON; values JSON cannot hold become strings."""
    try:
        return json.dumps(fields, allow_nan=False, separators=(",", ":"), default=_fallback)
    except (ValueError, TypeError):  # NaN/infinity or a key that is not a string
        return json.dumps(_jsonable(fields), allow_nan=False, separators=(",", ":"))


def _fallback(value: object) -> object:
    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    if isinstance(value, set | frozenset):
        return sorted(map(str, value))
    return str(value)


def _jsonable(value: object) -> object:
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if value is None or isinstance(value, str | bool | int | float):
        return value
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return _jsonable(_fallback(value))


def _utc(seconds: float) -> str:
    return datetime.fromtimestamp(seconds, UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def _number(x: float | None) -> str:
    return "null" if x is None else repr(x)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def _torn_tail_length(path: Path, size: int) -> int:
    """Bytes after the last newline of a non-empty file (0: it ends with a newline)."""
    with path.open("rb") as f:
        block = min(size, 64 * 1024)
        f.seek(size - block)
        tail = f.read(block)
    if tail.endswith(b"\n"):
        return 0
    cut = tail.rfind(b"\n")
    return len(tail) - (cut + 1) if cut >= 0 else len(tail)


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
