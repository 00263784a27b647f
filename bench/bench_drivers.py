"""CAN driver throughput: decode + validate frames/s on one core, and the listener's cost.

A saturated 500 kbit/s bus carries about 4,000 frames/s; the target is >= 20,000 frames/s
(5x headroom) for decode + validate, i.e. <= 50 us per frame. The listener row measures
one frame from the moment the listener stamps it with ``time.monotonic()`` to its
latest-value store (plus the waiters' notification): the receive-side share of the
control tick's latency budget (DESIGN.md §7).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import can
import numpy as np

from paretochair.drivers.bus import BusConfig, open_bus
from paretochair.drivers.codec import Codec
from paretochair.drivers.decoder import FrameDecoder
from paretochair.drivers.e2e import E2EConfig
from paretochair.drivers.messages import (
    Battery,
    DaemonStatus,
    EStopState,
    EStopSwitch,
    Joystick,
    MessageValue,
    Mode,
    NodeState,
    Odometry,
    RangeGroup,
    RangeSegment,
    SimClock,
    StopReason,
    VelocityCommand,
)
from paretochair.drivers.receiver import Receiver, ReceiverConfig
from paretochair.drivers.writer import FrameEncoder

try:
    from bench.common import print_table, time_calls
except ImportError:  # run as a script from bench/
    from common import print_table, time_calls  # type: ignore[no-redef]

TARGET_FPS = 20_000


def _constant(value: MessageValue) -> Callable[[], MessageValue]:
    return lambda: value


def chair_traffic(codec: Codec, seconds: float, rng: np.random.Generator) -> list[can.Message]:
    """Frames of every periodic message at its nominal rate, time-stamped, counters in order."""
    enc = FrameEncoder(codec)
    makers: dict[str, Callable[[], MessageValue]] = {
        "EStopState": lambda: EStopState(EStopSwitch.RELEASED),
        "VelocityCommand": lambda: VelocityCommand(
            float(rng.uniform(0, 0.6)), float(rng.uniform(-0.7, 0.7)), Mode.SHARED, True
        ),
        "Joystick": lambda: Joystick(
            int(rng.integers(-100, 101)), int(rng.integers(-100, 101)), True, False
        ),
        "Ranges": lambda: RangeGroup(
            0, tuple(RangeSegment(i, float(rng.integers(0, 401)) / 100, True) for i in range(5))
        ),
        "Odometry": lambda: Odometry(float(rng.uniform(0, 0.6)), float(rng.uniform(-0.7, 0.7))),
        "SimClock": lambda: SimClock(float(rng.uniform(0, 1e4))),
        "DaemonStatus": lambda: DaemonStatus(3, True, Mode.SHARED, StopReason.NONE),
        "Battery": lambda: Battery(int(rng.integers(0, 101)), False),
    }
    for node in codec.heartbeat_nodes:
        beat = codec.heartbeat(node, NodeState.OPERATIONAL, 12.0)
        makers[codec.spec_for(beat).name] = _constant(beat)
    events = []
    for name in makers:
        period = codec.protocol.message(name).cycle_time
        events += [(k * period, name) for k in range(int(seconds / period))]
    events.sort()
    frames = []
    for t, name in events:
        msg = enc.encode(makers[name]())
        msg.timestamp = t
        frames.append(msg)
    return frames


def bench_decoder(codec: Codec, frames: list[can.Message], rounds: int) -> tuple[float, float]:
    """Best-of-rounds frames/s of FrameDecoder.feed, and the share accepted."""
    best = 0.0
    accepted = 0
    warm = FrameDecoder(codec, simulation=True)
    for msg in frames[:500]:  # warm caches and lazy imports before timing
        warm.feed(msg, msg.timestamp)
    for _ in range(rounds):
        decoder = FrameDecoder(codec, simulation=True)
        feed = decoder.feed
        t0 = time.perf_counter()
        for msg in frames:
            feed(msg, msg.timestamp)
        dt = time.perf_counter() - t0
        best = max(best, len(frames) / dt)
        accepted = decoder.counts().total_accepted
    return best, accepted / len(frames)


def bench_cantools(codec: Codec, frames: list[can.Message], rounds: int) -> float:
    """Best-of-rounds frames/s of cantools' raw decode alone (no validation)."""
    by_id = codec.protocol.by_id
    best = 0.0
    for msg in frames[:500]:
        by_id[msg.arbitration_id].db_message.decode(msg.data, decode_choices=False, scaling=False)
    for _ in range(rounds):
        t0 = time.perf_counter()
        for msg in frames:
            by_id[msg.arbitration_id].db_message.decode(
                msg.data, decode_choices=False, scaling=False
            )
        best = max(best, len(frames) / (time.perf_counter() - t0))
    return best


def bench_listener(codec: Codec, frames: list[can.Message]) -> np.ndarray:
    """Seconds per frame from the listener's monotonic stamp to its latest-value store."""
    with open_bus(BusConfig(interface="virtual", channel="bench-listener")) as bus:
        receiver = Receiver(bus, ReceiverConfig(simulation=True, e2e=_no_timeouts()), codec)
        try:
            listener = receiver._listener  # the Notifier's own callback, driven directly
            it = iter(frames * 2)
            return time_calls(lambda: listener.on_message_received(next(it)), len(frames) - 20)
        finally:
            receiver.close()


def _no_timeouts() -> E2EConfig:
    # Frames are fed faster than their nominal rate: gaps never exceed a time-out anyway,
    # but the stamps are real monotonic times, so switch the gap check off.
    return E2EConfig(timeout_cycles=None)


def bench_threaded(codec: Codec, frames: list[can.Message]) -> float:
    """Frames/s through python-can's virtual bus and the Notifier thread, end to end."""
    with (
        open_bus(BusConfig(interface="virtual", channel="bench-e2e")) as tx,
        open_bus(BusConfig(interface="virtual", channel="bench-e2e")) as rx,
        Receiver(rx, ReceiverConfig(simulation=True, e2e=_no_timeouts()), codec) as receiver,
    ):
        t0 = time.perf_counter()
        for msg in frames:
            tx.bus.send(msg)
        snap = receiver.wait_for(lambda s: s.health.counts.frames >= len(frames), 60.0)
        dt = time.perf_counter() - t0
        if snap is None:
            raise RuntimeError("the receiver did not get every frame")
    return len(frames) / dt


def main(smoke: bool = False) -> None:
    codec = Codec()
    rng = np.random.default_rng(0)
    seconds = 2.0 if smoke else 30.0
    frames = chair_traffic(codec, seconds, rng)
    rounds = 1 if smoke else 5
    fps, share = bench_decoder(codec, frames, rounds)
    raw_fps = bench_cantools(codec, frames, rounds)
    per_frame = bench_listener(codec, frames[: 2000 if smoke else 20_000])
    threaded = bench_threaded(codec, frames[: 1000 if smoke else 10_000])
    load = codec.protocol.nominal_load([n for n in codec.protocol.messages if n != "EStopReset"])
    print_table(
        f"CAN decode + validate, one core ({len(frames)} frames of nominal chair traffic, "
        f"{share:.0%} accepted)",
        ["path", "frames/s", "us/frame", f">= {TARGET_FPS:,}/s"],
        [
            ("cantools raw decode only", f"{raw_fps:,.0f}", f"{1e6 / raw_fps:.1f}", "-"),
            (
                "FrameDecoder.feed (length, CRC, ranges, copies, E2E, typed value)",
                f"{fps:,.0f}",
                f"{1e6 / fps:.1f}",
                "yes" if fps >= TARGET_FPS else "NO",
            ),
            (
                "virtual bus + Notifier thread + Receiver, end to end",
                f"{threaded:,.0f}",
                f"{1e6 / threaded:.1f}",
                "-",
            ),
        ],
    )
    print_table(
        "Receiver listener: monotonic stamp -> latest-value store (us per frame)",
        ["frames", "median", "p99", "max"],
        [
            (
                len(per_frame),
                f"{np.median(per_frame) * 1e6:.1f}",
                f"{np.percentile(per_frame, 99) * 1e6:.1f}",
                f"{per_frame.max() * 1e6:.1f}",
            )
        ],
    )
    print_table(
        "Nominal bus load of chair.dbc (worst-case bit stuffing)",
        ["frames/s", "kbit/s", "share of 500 kbit/s", "decode headroom"],
        [
            (
                f"{load.frames_per_second:.0f}",
                f"{load.bits_per_second / 1e3:.1f}",
                f"{load.fraction:.1%}",
                f"{fps / 4000:.1f}x a saturated bus",
            )
        ],
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--smoke", action="store_true", help="short run, for CI")
    main(ap.parse_args().smoke)
