"""``paretochair can record | replay | decode``: CAN sessions to and from log files.

Thin: parses arguments and calls :mod:`paretochair.drivers.canlog`.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
from collections.abc import Iterator
from types import FrameType

from ...drivers.bus import BusConfig, open_bus
from ...drivers.canlog import (
    decode_log,
    format_frame,
    format_summary,
    record,
    replay,
)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``can`` sub-command and its own sub-commands."""
    parser = sub.add_parser("can", help="record, replay and decode CAN sessions")
    can_sub = parser.add_subparsers(dest="can_command", required=True, metavar="ACTION")

    rec = can_sub.add_parser("record", help="record a bus to a .blf or .asc file")
    _bus_arguments(rec)
    rec.add_argument("-o", "--output", required=True, help="log file (.blf or .asc)")
    rec.add_argument("--duration", type=float, help="stop after this many seconds")
    rec.add_argument("--count", type=int, help="stop after this many frames")
    rec.set_defaults(handler=run_record)

    rep = can_sub.add_parser("replay", help="replay a .blf or .asc file onto a bus")
    rep.add_argument("file", help="log file (.blf or .asc)")
    _bus_arguments(rep)
    pace = rep.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=float, default=1.0, help="speed factor (default 1)")
    pace.add_argument(
        "--as-fast-as-possible", action="store_true", help="ignore the recorded timing"
    )
    rep.add_argument(
        "--allow-commands",
        action="store_true",
        help="permit velocity-command, e-stop and joystick frames on a non-virtual bus",
    )
    rep.set_defaults(handler=run_replay)

    dec = can_sub.add_parser("decode", help="print the decoded, validated frames of a log")
    dec.add_argument("file", help="log file (.blf or .asc)")
    dec.add_argument("--summary", action="store_true", help="print only the summary")
    dec.set_defaults(handler=run_decode)


def _bus_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--interface", default="socketcan", help="python-can interface")
    parser.add_argument("--channel", default="can0", help="channel, e.g. can0 or vcan0")
    parser.add_argument(
        "--bitrate", type=int, default=BusConfig.bitrate, help="bit/s (not for socketcan)"
    )


def _bus_config(args: argparse.Namespace) -> BusConfig:
    return BusConfig(interface=args.interface, channel=args.channel, bitrate=args.bitrate)


@contextlib.contextmanager
def _stop_on_signals(stop: threading.Event) -> Iterator[None]:
    """SIGINT / SIGTERM end the recording cleanly (only possible in the main thread)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def run_record(args: argparse.Namespace) -> int:
    """Record until --duration, --count or SIGINT / SIGTERM."""
    stop = threading.Event()

    def started() -> None:
        print(f"recording {args.interface} {args.channel} to {args.output}", flush=True)

    with open_bus(_bus_config(args)) as bus, _stop_on_signals(stop):
        summary = record(
            bus,
            args.output,
            duration=args.duration,
            max_frames=args.count,
            stop=stop,
            on_started=started,
        )
    print(f"recorded {summary.frames} frames in {summary.seconds:.1f} s to {summary.path}")
    return 0


def run_replay(args: argparse.Namespace) -> int:
    """Replay a log; guarded frames need --allow-commands on a real bus."""
    config = _bus_config(args)
    with open_bus(config) as bus:
        summary = replay(
            args.file,
            bus,
            speed=args.speed,
            as_fast_as_possible=args.as_fast_as_possible,
            allow_guarded=args.allow_commands,
            is_virtual=config.is_virtual,
        )
    print(
        f"replayed {summary.frames} frames in {summary.seconds:.1f} s"
        + (
            f" ({summary.skipped_error_frames} error frames skipped)"
            if summary.skipped_error_frames
            else ""
        )
    )
    return 0


def run_decode(args: argparse.Namespace) -> int:
    """Print every frame with the DBC applied, then rejects and losses by reason."""
    frames, counts = decode_log(args.file)
    start: float | None = None
    out = sys.stdout
    for item in frames:
        if start is None:
            start = item.timestamp
        if not args.summary:
            out.write(format_frame(item, start) + "\n")
    for line in format_summary(counts()):
        out.write(line + "\n")
    return 0
