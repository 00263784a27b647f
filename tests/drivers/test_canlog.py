"""Record, replay and decode on the in-process virtual bus, through the library and the CLI."""

from __future__ import annotations

import threading

import can
import pytest

from paretochair.daemon.cli import main
from paretochair.drivers.bus import BusConfig, open_bus
from paretochair.drivers.canlog import (
    decode_log,
    format_frame,
    guarded_frames,
    record,
    replay,
)
from paretochair.drivers.decoder import Accepted, BusErrorFrame, Rejected, RejectReason
from paretochair.drivers.errors import CanLogError, ReplayRefusedError
from paretochair.drivers.health import CAN_ERR_BUSOFF
from paretochair.drivers.messages import Joystick
from paretochair.drivers.receiver import Receiver, ReceiverConfig
from paretochair.drivers.writer import FrameEncoder

from .helpers import CODEC, MESSAGE_NAMES, WAIT, example_value, frame, must, unique_channel, wait


def _session() -> list[can.Message]:
    """A short chair session: every message twice, a corrupt frame, a gap, an error frame."""
    enc = FrameEncoder(CODEC)
    frames = []
    for _ in range(2):
        frames += [enc.encode(example_value(n)) for n in MESSAGE_NAMES]
    bad = enc.encode(Joystick(1, 2, False, False))
    bad.data[2] ^= 0x04
    frames.append(bad)  # bad CRC; its counter is consumed, so the next joystick shows a loss
    frames.append(enc.encode(Joystick(5, 6, True, False)))  # lost 1: withheld, resyncing
    frames.append(enc.encode(Joystick(5, 6, True, False)))  # trusted again
    frames.append(frame(0x7AB, [1, 2, 3]))
    frames.append(frame(CAN_ERR_BUSOFF, bytes(8), is_error_frame=True, is_extended_id=True))
    for i, f in enumerate(frames):
        f.timestamp = 1000.0 + i * 0.001
        f.channel = "vcan0"
    return frames


def _write_log(path, frames) -> None:
    writer = can.Logger(path)
    for f in frames:
        writer.on_message_received(f)
    writer.stop()


class Sender(threading.Thread):
    """Keeps sending numbered frames until stopped (the recorder may start late)."""

    def __init__(self, channel):
        super().__init__(daemon=True)
        self.channel = channel
        self.stop = threading.Event()
        self.sent = 0

    def run(self):
        with can.Bus(interface="virtual", channel=self.channel) as bus:
            while not self.stop.is_set():
                bus.send(frame(0x100 + self.sent % 256, self.sent.to_bytes(4, "little")))
                self.sent += 1
                self.stop.wait(0.0005)


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_record_library_writes_a_complete_file(tmp_path, suffix):
    channel = unique_channel()
    path = tmp_path / f"session{suffix}"
    sender = Sender(channel)
    with open_bus(BusConfig(interface="virtual", channel=channel)) as bus:
        sender.start()
        try:
            summary = record(bus, path, max_frames=50, duration=WAIT)
        finally:
            sender.stop.set()
            sender.join()
    assert summary.frames == 50
    got = list(can.LogReader(path))
    assert len(got) == 50
    numbers = [int.from_bytes(bytes(m.data), "little") for m in got]
    assert numbers == list(range(numbers[0], numbers[0] + 50))  # contiguous, none dropped


def test_record_stops_on_event_and_duration(tmp_path):
    with open_bus(BusConfig(interface="virtual", channel=unique_channel())) as bus:
        stop = threading.Event()
        stop.set()
        assert record(bus, tmp_path / "a.blf", stop=stop).frames == 0
        assert record(bus, tmp_path / "b.asc", duration=0.05).frames == 0
    assert (tmp_path / "a.blf").exists()
    assert (tmp_path / "b.asc").exists()


def test_record_refuses_bad_arguments(tmp_path):
    with open_bus(BusConfig(interface="virtual", channel=unique_channel())) as bus:
        with pytest.raises(CanLogError, match=r"unsupported log format '.txt'"):
            record(bus, tmp_path / "x.txt", duration=1)
        with pytest.raises(CanLogError, match="duration"):
            record(bus, tmp_path / "x.blf", duration=-1)
        with pytest.raises(CanLogError, match="max_frames"):
            record(bus, tmp_path / "x.blf", max_frames=0)


def test_record_reports_a_failing_bus_and_still_closes_the_file(tmp_path):
    bus = open_bus(BusConfig(interface="virtual", channel=unique_channel()))
    bus.close()
    with pytest.raises(CanLogError, match="receive failed"):
        record(bus.bus, tmp_path / "broken.blf", duration=1)
    assert list(can.LogReader(tmp_path / "broken.blf")) == []


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_replay_as_fast_as_possible_delivers_every_frame(tmp_path, suffix):
    path = tmp_path / f"s{suffix}"
    frames = _session()
    _write_log(path, frames)
    channel = unique_channel()
    with (
        open_bus(BusConfig(interface="virtual", channel=channel)) as tx,
        open_bus(BusConfig(interface="virtual", channel=channel)) as rx,
        Receiver(rx, ReceiverConfig(simulation=True)) as receiver,
    ):
        summary = replay(path, tx, as_fast_as_possible=True)
        n = len(frames) - 1  # the error frame is not replayed
        snap = wait(receiver, lambda s: s.health.counts.frames == n)
    assert summary.frames == n
    assert summary.skipped_error_frames == 1
    assert must(snap.joystick).value == Joystick(5, 6, True, False)
    assert snap.health.counts.rejects_by_reason()[RejectReason.BAD_CRC] == 1


def test_replay_keeps_the_recorded_pace_scaled(tmp_path):
    path = tmp_path / "paced.blf"
    frames = [frame(0x123, [i]) for i in range(3)]
    for i, f in enumerate(frames):
        f.timestamp = 50.0 + i * 0.1
    _write_log(path, frames)
    channel = unique_channel()
    with (
        open_bus(BusConfig(interface="virtual", channel=channel)) as tx,
        open_bus(BusConfig(interface="virtual", channel=channel)) as rx,
    ):
        summary = replay(path, tx, speed=4.0)
        got = [must(rx.bus.recv(1.0)) for _ in frames]
    assert [m.data[0] for m in got] == [0, 1, 2]
    assert summary.frames == 3
    with pytest.raises(CanLogError, match="speed"):
        replay(path, tx, speed=0)


def test_replay_refuses_guarded_frames_on_a_real_bus(tmp_path):
    path = tmp_path / "cmds.blf"
    _write_log(path, _session())
    assert guarded_frames(path) == {
        "EStopReset": 2,
        "EStopState": 2,
        "Joystick": 5,
        "VelocityCommand": 2,
    }
    channel = unique_channel()
    with (
        open_bus(BusConfig(interface="virtual", channel=channel)) as tx,
        open_bus(BusConfig(interface="virtual", channel=channel)) as rx,
    ):
        with pytest.raises(ReplayRefusedError, match="VelocityCommand x2"):
            replay(path, tx, is_virtual=False, as_fast_as_possible=True)
        assert rx.bus.recv(0) is None  # nothing half-sent
        allowed = replay(path, tx, is_virtual=False, allow_guarded=True, as_fast_as_possible=True)
        assert allowed.frames > 0


def test_replay_of_a_log_without_guarded_frames_needs_no_permission(tmp_path):
    path = tmp_path / "sensors.asc"
    _write_log(path, [FrameEncoder(CODEC).encode(example_value("Battery"))])
    with open_bus(BusConfig(interface="virtual", channel=unique_channel())) as tx:
        assert replay(path, tx, is_virtual=False, as_fast_as_possible=True).frames == 1


def test_missing_and_corrupt_logs(tmp_path):
    with pytest.raises(CanLogError, match="no such log file"):
        list(decode_log(tmp_path / "none.blf")[0])
    corrupt = tmp_path / "corrupt.blf"
    corrupt.write_bytes(b"LOGG" + bytes(40))
    with pytest.raises(CanLogError, match=r"corrupt.blf"):
        list(decode_log(corrupt)[0])


def test_decode_log_validates_like_the_receiver(tmp_path):
    path = tmp_path / "s.blf"
    frames = _session()
    _write_log(path, frames)
    stream, counts = decode_log(path)
    items = list(stream)
    assert len(items) == len(frames)
    c = counts()
    assert c.rejects_by_reason() == {
        RejectReason.UNSYNCED: 7,
        RejectReason.BAD_CRC: 1,
        RejectReason.UNKNOWN_ID: 1,
    }
    assert c.lost == {"Joystick": 1}
    assert c.error_frames == 1
    joysticks = [i.outcome for i in items if getattr(i.outcome, "message", "") == "Joystick"]
    assert isinstance(joysticks[-2], Rejected)
    assert joysticks[-2].reason is RejectReason.UNSYNCED
    assert joysticks[-1] == Accepted("Joystick", Joystick(5, 6, True, False), 4, 0)
    lines = [format_frame(i, items[0].timestamp) for i in items]
    assert any("REJECTED Joystick: bad_crc" in line for line in lines)
    assert any("ERROR FRAME bus_off -> bus_off" in line for line in lines)
    assert any(" 030  [6]" in line and "Joystick x=5 y=6" in line for line in lines)
    assert isinstance(items[-1].outcome, BusErrorFrame)
    assert isinstance(items[-2].outcome, Rejected)


# ----------------------------------------------------------------------------- CLI


def test_cli_record_in_a_thread(tmp_path):
    channel = unique_channel()
    path = tmp_path / "cli.blf"
    sender = Sender(channel)
    sender.start()
    try:
        code = main(
            [
                "can",
                "record",
                "--interface",
                "virtual",
                "--channel",
                channel,
                "-o",
                str(path),
                "--count",
                "30",
                "--duration",
                str(WAIT),
            ]
        )
    finally:
        sender.stop.set()
        sender.join()
    assert code == 0
    assert len(list(can.LogReader(path))) == 30


def test_cli_replay_and_decode(tmp_path, capsys):
    path = tmp_path / "s.asc"
    frames = _session()
    _write_log(path, frames)
    channel = unique_channel()
    with (
        open_bus(BusConfig(interface="virtual", channel=channel)) as rx,
        Receiver(rx, ReceiverConfig(simulation=True)) as receiver,
    ):
        code = main(
            [
                "can",
                "replay",
                str(path),
                "--interface",
                "virtual",
                "--channel",
                channel,
                "--as-fast-as-possible",
            ]
        )
        assert code == 0
        snap = wait(receiver, lambda s: s.health.counts.frames == len(frames) - 1)
    assert snap is not None
    assert must(snap.battery).value == example_value("Battery")
    assert f"replayed {len(frames) - 1} frames" in capsys.readouterr().out

    assert main(["can", "decode", str(path)]) == 0
    out = capsys.readouterr().out
    assert "REJECTED Joystick: bad_crc" in out
    assert "rejected by reason:" in out
    assert "  bad_crc: 1" in out
    assert "  unsynced: 7" in out
    assert "lost (counter gaps):" in out
    assert "  Joystick: 1" in out
    assert main(["can", "decode", "--summary", str(path)]) == 0
    summary = capsys.readouterr().out
    assert "REJECTED" not in summary
    assert f"{len(frames)} frames:" in summary


def test_cli_errors_are_one_line(tmp_path, capsys):
    assert main(["can", "decode", str(tmp_path / "nope.blf")]) == 1
    assert "no such log file" in capsys.readouterr().err
    assert main(["can", "record", "--interface", "virtul", "--channel", "x", "-o", "x.blf"]) == 1
    assert "valid interfaces are" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["can", "replay", "x.blf", "--speed", "2", "--as-fast-as-possible"])
