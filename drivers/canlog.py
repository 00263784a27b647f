"""Recording, replaying and decoding CAN sessions with python-can's log formats.

- :func:`record` writes every frame from a bus to a ``.blf`` or ``.asc`` file through
  ``can.Logger`` (the file is complete once the function returns);
- :func:`replay` plays a file back onto a bus through ``can.LogReader`` and
  ``can.MessageSync`` at the recorded pace, scaled, or as fast as possible. It refuses to
  put *guarded* frames (the DBC's ``ReplayGuarded`` messages: velocity command, e-stop,
  e-stop reset, joystick) on anything but the in-process ``virtual`` bus unless
  explicitly allowed, because on a real chair they move it or release its e-stop;
- :func:`decode_log` runs a file through the same validation as the live receiver (the
  E2E time-outs use the recorded timestamps) and yields one outcome per frame.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path

import can
from can.interfaces.virtual import VirtualBus

from .bus import CanBus, as_can_bus
from .codec import Codec
from .decoder import (
    Accepted,
    BusErrorFrame,
    DecodeCounts,
    FrameDecoder,
    Ignored,
    Outcome,
    Rejected,
)
from .e2e import E2EConfig
from .errors import CanLogError, ReplayRefusedError

#: Log formats the chair's tools write and read.
SUPPORTED_SUFFIXES = (".blf", ".asc")


def check_log_path(path: str | Path) -> Path:
    """``path`` as a Path, if its suffix is a supported log format.

    Raises:
        CanLogError: another suffix.
    """
    path = Path(path)
    if path.suffix.lower() not in SUPPORTED_SUFFIXES:
        raise CanLogError(
            f"{path}: unsupported log format {path.suffix!r}; use one of {list(SUPPORTED_SUFFIXES)}"
        )
    return path


@dataclass(frozen=True)
class RecordSummary:
    """What :func:`record` wrote."""

    path: Path
    """The log file."""
    frames: int
    """Frames written (error frames included)."""
    seconds: float
    """How long recording ran."""


def record(
    bus: CanBus | can.BusABC,
    path: str | Path,
    duration: float | None = None,
    max_frames: int | None = None,
    stop: threading.Event | None = None,
    on_started: Callable[[], None] | None = None,
) -> RecordSummary:
    """Write every frame received on ``bus`` to ``path`` until a stop condition.

    Receiving happens in the calling thread, so a receive error ends the recording with
    an exception instead of silently stopping the data (the file is still closed and
    complete).

    Args:
        bus: The bus to record.
        path: A ``.blf`` or ``.asc`` file (overwritten).
        duration: Stop after this many seconds (None: no limit).
        max_frames: Stop after this many frames (None: no limit).
        stop: Stop when this event is set.
        on_started: Called once the log file is open and frames are being read.

    Raises:
        CanLogError: bad arguments, the file cannot be written, or receiving failed.
    """
    path = check_log_path(path)
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise CanLogError(f"record: duration must be > 0 seconds, got {duration}")
    if max_frames is not None and max_frames < 1:
        raise CanLogError(f"record: max_frames must be >= 1, got {max_frames}")
    raw_bus = as_can_bus(bus)
    try:
        writer = can.Logger(path)
    except (OSError, ValueError) as err:
        raise CanLogError(f"{path}: cannot write the log: {err}") from err
    frames = 0
    start = time.monotonic()
    deadline = None if duration is None else start + duration
    try:
        if on_started is not None:
            on_started()
        while True:
            if stop is not None and stop.is_set():
                break
            if max_frames is not None and frames >= max_frames:
                break
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                break
            wait = 0.1 if deadline is None else min(0.1, deadline - now)
            try:
                msg = raw_bus.recv(timeout=wait)
            except (can.CanError, OSError) as err:
                raise CanLogError(f"recording to {path} stopped: receive failed: {err}") from err
            if msg is not None:
                writer.on_message_received(msg)
                frames += 1
    finally:
        writer.stop()
    return RecordSummary(path, frames, time.monotonic() - start)


@dataclass(frozen=True)
class ReplaySummary:
    """What :func:`replay` sent."""

    frames: int
    """Frames sent."""
    skipped_error_frames: int
    """Error frames in the log (not replayed: they describe the recording bus)."""
    seconds: float
    """How long replaying took."""


def guarded_frames(path: str | Path, codec: Codec | None = None) -> dict[str, int]:
    """Count the frames of ``ReplayGuarded`` messages in a log, by message name."""
    codec = codec if codec is not None else Codec()
    guarded = {s.frame_id: s.name for s in codec.protocol.messages.values() if s.replay_guarded}
    found: Counter[str] = Counter()
    for msg in _read(path):
        if not msg.is_error_frame and not msg.is_extended_id and msg.arbitration_id in guarded:
            found[guarded[msg.arbitration_id]] += 1
    return dict(found)


def replay(
    path: str | Path,
    bus: CanBus | can.BusABC,
    *,
    speed: float = 1.0,
    as_fast_as_possible: bool = False,
    allow_guarded: bool = False,
    is_virtual: bool | None = None,
    codec: Codec | None = None,
    send_timeout: float = 1.0,
) -> ReplaySummary:
    """Send the frames of a log onto ``bus``.

    Args:
        path: A ``.blf`` or ``.asc`` file.
        bus: Where to send.
        speed: Replay speed factor (2.0 = twice as fast as recorded).
        as_fast_as_possible: Ignore the recorded timing.
        allow_guarded: Permit guarded frames (commands, e-stop) on a non-virtual bus.
        is_virtual: Whether ``bus`` is python-can's in-process ``virtual`` bus (default:
            derived from the bus).
        codec: Protocol that says which messages are guarded.
        send_timeout: How long one send may wait for room in the transmit queue: replay
            is not the control loop, so it waits rather than drop a frame.

    Raises:
        ReplayRefusedError: guarded frames, a non-virtual bus and no permission; nothing
            was sent.
        CanLogError: bad arguments, unreadable file, or a send failed.
    """
    path = check_log_path(path)
    if not (math.isfinite(speed) and speed > 0):
        raise CanLogError(f"replay: speed must be > 0, got {speed}")
    raw_bus = as_can_bus(bus)
    if is_virtual is None:
        is_virtual = isinstance(raw_bus, VirtualBus)
    if not is_virtual and not allow_guarded:
        found = guarded_frames(path, codec)
        if found:
            listing = ", ".join(f"{n} x{c}" for n, c in sorted(found.items()))
            raise ReplayRefusedError(
                f"{path}: holds command / e-stop frames ({listing}); refusing to put them on "
                "a real bus (allow them explicitly, e.g. --allow-commands)"
            )
    sent = skipped = 0
    start = time.monotonic()

    def data_frames() -> Iterator[can.Message]:
        # Error frames describe the recording bus; they are counted, not replayed.
        nonlocal skipped
        for m in _read(path):
            if m.is_error_frame:
                skipped += 1
            else:
                yield m

    paced = can.MessageSync(
        _rescaled(data_frames(), speed),
        timestamps=not as_fast_as_possible,
        gap=0.0,
    )
    for msg in paced:
        frame = can.Message(
            arbitration_id=msg.arbitration_id,
            data=msg.data,
            dlc=msg.dlc,
            is_extended_id=msg.is_extended_id,
            is_remote_frame=msg.is_remote_frame,
            is_fd=msg.is_fd,
            bitrate_switch=msg.bitrate_switch,
        )
        try:
            raw_bus.send(frame, timeout=send_timeout)
        except (can.CanError, OSError) as err:
            raise CanLogError(f"replay of {path} stopped after {sent} frames: {err}") from err
        sent += 1
    return ReplaySummary(sent, skipped, time.monotonic() - start)


def _rescaled(messages: Iterator[can.Message], speed: float) -> Iterator[can.Message]:
    first: float | None = None
    for msg in messages:
        if speed != 1.0:
            if first is None:
                first = msg.timestamp
            msg.timestamp = first + (msg.timestamp - first) / speed
        yield msg


def _read(path: str | Path) -> Iterator[can.Message]:
    path = check_log_path(path)
    if not path.is_file():
        raise CanLogError(f"{path}: no such log file")
    try:
        reader = can.LogReader(path)
    except Exception as err:  # python-can's readers fail on a corrupt header in many ways
        raise CanLogError(f"{path}: cannot read the log: {type(err).__name__}: {err}") from err
    try:
        yield from reader
    except Exception as err:  # python-can's readers fail on a corrupt file in many ways
        raise CanLogError(f"{path}: cannot read the log: {type(err).__name__}: {err}") from err
    finally:
        reader.stop()


@dataclass(frozen=True)
class DecodedFrame:
    """One frame of a log and what validation made of it."""

    timestamp: float
    """Recorded timestamp (seconds)."""
    channel: str
    """Recorded channel."""
    frame: can.Message
    """The frame as recorded."""
    outcome: Outcome
    """Accepted, rejected, ignored or an error frame."""


def decode_log(
    path: str | Path,
    codec: Codec | None = None,
    e2e: E2EConfig | None = None,
) -> tuple[Iterator[DecodedFrame], Callable[[], DecodeCounts]]:
    """Validate every frame of a log as the live receiver would.

    Returns:
        An iterator of decoded frames, and a function that returns the counters so far
        (call it after exhausting the iterator for the summary).
    """
    decoder = FrameDecoder(codec, e2e, None, simulation=True)

    def frames() -> Iterator[DecodedFrame]:
        for msg in _read(path):
            outcome = decoder.feed(msg, msg.timestamp)
            yield DecodedFrame(msg.timestamp, str(msg.channel or ""), msg, outcome)

    return frames(), decoder.counts


def format_frame(item: DecodedFrame, start: float) -> str:
    """One candump-like line: time, identifier, length, data, then the decoded meaning."""
    msg = item.frame
    ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    data = " ".join(f"{b:02X}" for b in msg.data)
    head = f"({item.timestamp - start:12.6f}) {ident:>8}  [{msg.dlc}]  {data:<23}"
    outcome = item.outcome
    if isinstance(outcome, Accepted):
        lost = f"  (lost {outcome.lost})" if outcome.lost else ""
        return f"{head}  {outcome.message} {_describe(outcome.value)}{lost}"
    if isinstance(outcome, Rejected):
        return f"{head}  REJECTED {outcome.message}: {outcome.reason} ({outcome.detail})"
    if isinstance(outcome, Ignored):
        return f"{head}  ignored {outcome.message}"
    if isinstance(outcome, BusErrorFrame):
        kinds = ", ".join(sorted(outcome.info.kinds)) or "unspecified"
        state = f" -> {outcome.info.state}" if outcome.info.state else ""
        return f"{head}  ERROR FRAME {kinds}{state}"
    raise TypeError(f"unknown outcome {outcome!r}")  # pragma: no cover


def _describe(value: object) -> str:
    if not is_dataclass(value):
        return repr(value)
    parts = []
    for f in fields(value):
        v = getattr(value, f.name)
        if isinstance(v, tuple):
            v = "[" + ", ".join(_describe(x) for x in v) + "]"
        elif isinstance(v, float):
            v = f"{v:g}"
        parts.append(f"{f.name}={v}")
    return " ".join(parts)


def format_summary(counts: DecodeCounts) -> list[str]:
    """Summary lines: totals, rejects by reason and by message, losses by message."""
    lines = [
        f"{counts.frames} frames: {counts.total_accepted} accepted, {counts.total_rejected} "
        f"rejected, {counts.total_ignored} ignored, {counts.error_frames} error frames"
    ]
    by_reason = counts.rejects_by_reason()
    if by_reason:
        lines.append("rejected by reason:")
        lines += [f"  {reason}: {n}" for reason, n in sorted(by_reason.items())]
        lines.append("rejected by message:")
        lines += [
            f"  {name} {reason}: {n}" for (name, reason), n in sorted(counts.rejected.items())
        ]
    if counts.lost:
        lines.append("lost (counter gaps):")
        lines += [f"  {name}: {n}" for name, n in sorted(counts.lost.items())]
    if counts.timeouts:
        lines.append("time-outs (gaps longer than the E2E time-out):")
        lines += [f"  {name}: {n}" for name, n in sorted(counts.timeouts.items())]
    return lines
