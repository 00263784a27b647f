"""``paretochair can record | replay | decode | keygen``: CAN sessions and CAN keys.

Thin: parses arguments and calls :mod:`paretochair.drivers.canlog` (logs: candump ``-l``
``.log``, ``.asc``, ``.blf``) and :mod:`paretochair.drivers.secoc` (key files of the
authenticated profile).
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
from collections.abc import Iterator
from types import FrameType

from ...drivers.bus import DEFAULT_BITRATE, BusConfig, open_bus
from ...drivers.canlog import (
    check_replay,
    check_speed,
    decode_log,
    format_frame,
    format_summary,
    record,
    replay,
)
from ...drivers.secoc import new_key_file, write_key_file
from . import help_of

LOG_FORMATS = "candump -l .log, .asc or .blf"


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``can`` sub-command and its own sub-commands."""
    parser = sub.add_parser("can", help=help_of("can"))
    can_sub = parser.add_subparsers(dest="can_command", required=True, metavar="ACTION")

    rec = can_sub.add_parser("record", help=f"record a bus to a log file ({LOG_FORMATS})")
    _bus_arguments(rec)
    rec.add_argument("-o", "--output", required=True, help=f"log file ({LOG_FORMATS})")
    rec.add_argument("--duration", type=float, help="stop after this many seconds")
    rec.add_argument("--count", type=int, help="stop after this many frames")
    rec.set_defaults(handler=run_record)

    rep = can_sub.add_parser("replay", help=f"replay a log file ({LOG_FORMATS}) onto a bus")
    rep.add_argument("file", help=f"log file ({LOG_FORMATS})")
    _bus_arguments(rep)
    pace = rep.add_mutually_exclusive_group()
    pace.add_argument(
        "--speed", type=float, default=1.0, help="speed factor 0.001..1000 (default 1)"
    )
    pace.add_argument(
        "--as-fast-as-possible", action="store_true", help="ignore the recorded timing"
    )
    rep.add_argument(
        "--allow-chair-frames",
        "--allow-commands",
        dest="allow_chair_frames",
        action="store_true",
        help="permit frames of chair nodes (every DBC message: commands, e-stop, joystick, "
        "ranges, odometry, battery, ...) on a non-virtual bus",
    )
    rep.set_defaults(handler=run_replay)

    dec = can_sub.add_parser("decode", help="print the decoded, validated frames of a log")
    dec.add_argument("file", help=f"log file ({LOG_FORMATS})")
    dec.add_argument("--summary", action="store_true", help="print only the summary")
    dec.set_defaults(handler=run_decode)

    key = can_sub.add_parser(
        "keygen", help="write a new key file of the authenticated profile (mode 0600)"
    )
    key.add_argument(
        "--group", required=True, help="authentication group: estop_state, estop_reset, command"
    )
    key.add_argument("-o", "--output", required=True, help="key file to create (JSON)")
    key.add_argument("--key-id", type=int, default=0, help="the key's 2-bit id (default 0)")
    key.set_defaults(handler=run_keygen)


def _bus_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--interface", default="socketcan", help="python-can interface")
    parser.add_argument("--channel", default="can0", help="channel, e.g. can0 or vcan0")
    parser.add_argument(
        "--bitrate", type=int, default=DEFAULT_BITRATE, help="bit/s (not for socketcan)"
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
    """Replay a log; chair-node frames need --allow-chair-frames on a real bus."""
    check_speed(args.speed)
    config = _bus_config(args)
    # the file is read and judged before any bus is opened: nothing half-sent, ever
    check_replay(args.file, is_virtual=config.is_virtual, allow_guarded=args.allow_chair_frames)
    with open_bus(config) as bus:
        summary = replay(
            args.file,
            bus,
            speed=args.speed,
            as_fast_as_possible=args.as_fast_as_possible,
            allow_guarded=args.allow_chair_frames,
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


def run_keygen(args: argparse.Namespace) -> int:
    """Write a fresh random key of ``--group`` to ``--output`` (refuses to overwrite)."""
    keys = new_key_file(args.group, args.key_id)
    path = write_key_file(args.output, keys)
    print(f"key {args.key_id} of group {args.group} written to {path} (mode 0600)")
    return 0
