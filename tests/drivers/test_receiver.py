"""The Notifier-based receiver on python-can's virtual bus: latest values, health, failures."""

from __future__ import annotations

import threading
import time

import can
import pytest
from can.interfaces.virtual import VirtualBus

from paretochair.drivers.bus import BusConfig, open_bus
from paretochair.drivers.decoder import RejectReason
from paretochair.drivers.e2e import E2EConfig
from paretochair.drivers.errors import DriverConfigError
from paretochair.drivers.health import (
    CAN_ERR_BUSOFF,
    CAN_ERR_CRTL,
    CAN_ERR_RESTARTED,
    BusState,
    DriverFault,
)
from paretochair.drivers.messages import EStopSwitch, Joystick, NodeState, SimClock
from paretochair.drivers.receiver import Receiver, ReceiverConfig, stamped_values
from paretochair.drivers.writer import FrameWriter

from .helpers import CODEC, MESSAGE_NAMES, WAIT, example_value, frame, must, unique_channel, wait


@pytest.fixture
def pair():
    """Two virtual buses on one channel: (sender, receiver side)."""
    channel = unique_channel()
    with (
        open_bus(BusConfig(interface="virtual", channel=channel)) as tx,
        open_bus(BusConfig(interface="virtual", channel=channel)) as rx,
    ):
        yield tx, rx


def _frames_seen(n):
    return lambda s: s.health.counts.frames >= n


def test_every_group_is_kept_with_stamp_and_sequence(pair):
    tx, rx = pair
    writer = FrameWriter(tx)
    before = time.monotonic()
    with Receiver(rx, ReceiverConfig(simulation=True)) as receiver:
        sent = 0
        for _ in range(3):  # resync_frames=2: the first frame of each E2E message is withheld
            for name in MESSAGE_NAMES:
                writer.send(example_value(name))
                sent += 1
        snap = wait(receiver, _frames_seen(sent))
    assert snap is not None
    after = time.monotonic()
    assert must(snap.estop).value.state is EStopSwitch.RELEASED
    assert must(snap.estop_reset).value == example_value("EStopReset")
    assert must(snap.command).value == example_value("VelocityCommand")
    assert must(snap.joystick).value == example_value("Joystick")
    assert snap.ranges[0].value == example_value("Ranges")
    assert must(snap.odometry).value == example_value("Odometry")
    assert must(snap.battery).value == example_value("Battery")
    assert must(snap.status).value == example_value("DaemonStatus")
    assert must(snap.clock).value == example_value("SimClock")
    assert set(snap.heartbeats) == set(CODEC.heartbeat_nodes)
    assert snap.heartbeats["Motor"].value.state is NodeState.OPERATIONAL
    # E2E messages: first frame withheld (syncing), then trusted. Others: every frame.
    assert must(snap.joystick).seq == 2
    assert must(snap.battery).seq == 3
    for _, stamped in stamped_values(snap):
        assert before <= stamped.stamp <= after
        assert stamped.age(after) >= 0
    counts = snap.health.counts
    assert counts.rejects_by_reason() == {RejectReason.UNSYNCED: 6}
    assert snap.health.faults == frozenset()
    assert snap.health.reader_alive


def test_latest_value_wins_and_sequence_counts_up(pair):
    tx, rx = pair
    writer = FrameWriter(tx)
    with Receiver(rx, ReceiverConfig(e2e=E2EConfig(resync_frames=1))) as receiver:
        for x in range(-50, 51):
            writer.send(Joystick(x=x, y=0, enable=False, profile=False))
        snap = wait(receiver, _frames_seen(101))
    assert must(snap.joystick).value.x == 50
    assert must(snap.joystick).seq == 101
    assert snap.accepted_total == 101


def test_only_configured_messages_are_kept(pair):
    tx, rx = pair
    writer = FrameWriter(tx)
    config = ReceiverConfig(messages=("Battery",))
    with Receiver(rx, config) as receiver:
        writer.send(example_value("Battery"))
        writer.send(example_value("Joystick"))
        writer.send(example_value("SimClock"))
        snap = wait(receiver, _frames_seen(3))
    assert snap.battery is not None
    assert snap.joystick is None
    assert snap.clock is None
    assert snap.health.counts.ignored == {"Joystick": 1, "SimClock": 1}


def test_on_accept_callback_and_its_errors(pair):
    tx, rx = pair
    seen: list[str] = []

    def callback(name, stamped):
        seen.append(name)
        if name == "Battery":
            raise RuntimeError("observer bug")

    writer = FrameWriter(tx)
    with Receiver(rx, on_accept=callback) as receiver:
        writer.send(example_value("Battery"))
        writer.send(CODEC.heartbeat("Sim", NodeState.BOOT, 0.0))
        snap = wait(receiver, lambda s: len(s.heartbeats) == 1)
    assert seen == ["Battery", "HeartbeatSim"]
    assert snap.health.observer_errors == 1
    assert snap.health.reader_alive


def test_error_frames_become_bus_faults(pair):
    tx, rx = pair
    with Receiver(rx) as receiver:
        tx.bus.send(frame(CAN_ERR_CRTL, [0, 0x10, 0, 0, 0, 0, 0, 0], is_error_frame=True))
        snap = wait(receiver, lambda s: s.health.bus.error_frames == 1)
        assert snap.health.bus.state is BusState.ERROR_PASSIVE
        assert DriverFault.BUS_ERROR_PASSIVE in snap.health.faults
        tx.bus.send(frame(CAN_ERR_BUSOFF, bytes(8), is_error_frame=True))
        snap = wait(receiver, lambda s: s.health.bus.error_frames == 2)
        assert snap.health.faults == {DriverFault.BUS_OFF}
        tx.bus.send(frame(CAN_ERR_RESTARTED, bytes(8), is_error_frame=True))
        snap = wait(receiver, lambda s: s.health.bus.error_frames == 3)
        assert snap.health.faults == frozenset()
        assert snap.health.bus.entered[BusState.BUS_OFF] == 1


class FlakyBus(VirtualBus):
    """A virtual bus whose receive raises while ``failing`` is set, or ``fail_next`` times."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.failing = threading.Event()
        self.fail_next = 0
        self.failures = 0

    def _recv_internal(self, timeout):
        if self.failing.is_set() or self.fail_next > 0:
            self.fail_next -= 1
            self.failures += 1
            raise can.CanOperationError("injected receive failure")
        return super()._recv_internal(timeout)


def _config(**kw):
    kw.setdefault("poll_timeout_s", 0.05)
    kw.setdefault("error_backoff_s", 0.0)
    return ReceiverConfig(**kw)


def _reader_threads(channel):
    return [t for t in threading.enumerate() if channel in t.name and t.is_alive()]


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_notifier_death_is_a_fault_never_a_silent_stop():
    channel = unique_channel()
    with FlakyBus(channel) as rx, VirtualBus(channel) as tx:
        writer = FrameWriter(tx)
        with Receiver(rx, _config(max_consecutive_errors=3)) as receiver:
            writer.send(example_value("Battery"))
            wait(receiver, lambda s: s.battery is not None)
            rx.failing.set()
            snap = wait(receiver, lambda s: not s.health.reader_alive)
            assert snap is not None
            assert DriverFault.READER_DEAD in snap.health.faults
            assert snap.health.reader_errors == {"CanOperationError": 3}
            assert "injected receive failure" in must(snap.health.last_reader_error)
            # The thread really ended: nothing more is read even once the bus works again.
            deadline = time.monotonic() + WAIT
            while _reader_threads(channel) and time.monotonic() < deadline:
                time.sleep(0.01)
            assert not _reader_threads(channel)
            assert rx.failures == 3
            rx.failing.clear()
            writer.send(example_value("Battery"))
            time.sleep(0.1)
            later = receiver.snapshot()
            assert must(later.battery).seq == 1
            assert not later.health.reader_alive


def test_transient_receive_errors_are_counted_and_survived():
    channel = unique_channel()
    with FlakyBus(channel) as rx, VirtualBus(channel) as tx:
        writer = FrameWriter(tx)
        with Receiver(rx, _config(max_consecutive_errors=3)) as receiver:
            rx.fail_next = 2
            snap = wait(receiver, lambda s: bool(s.health.reader_errors))
            assert DriverFault.READER_ERROR in snap.health.faults
            snap = wait(receiver, lambda s: sum(s.health.reader_errors.values()) == 2)
            assert snap.health.reader_alive
            writer.send(example_value("Battery"))
            snap = wait(receiver, lambda s: s.battery is not None)
            assert snap.health.reader_alive
            assert DriverFault.READER_ERROR not in snap.health.faults
            assert snap.health.reader_errors == {"CanOperationError": 2}


def test_close_is_idempotent_and_marks_the_reader_stopped(pair):
    _, rx = pair
    receiver = Receiver(rx)
    receiver.close()
    receiver.close()
    snap = receiver.snapshot()
    assert not snap.health.reader_alive
    with Receiver(rx) as again:  # the bus can be read by a new receiver
        assert again.snapshot().health.reader_alive


def test_one_active_receiver_per_bus(pair):
    _, rx = pair
    with Receiver(rx), pytest.raises(DriverConfigError, match="multiple active Notifier"):
        Receiver(rx)


def test_wait_for_times_out_with_none(pair):
    _, rx = pair
    with Receiver(rx) as receiver:
        assert receiver.wait_for(lambda s: s.joystick is not None, 0.05) is None


def test_receiver_config_validation():
    cfg = ReceiverConfig.from_mapping(
        {"simulation": True, "e2e": {"resync_frames": 3}, "messages": ["Joystick"]}
    )
    assert cfg.e2e.resync_frames == 3
    assert cfg.messages == ("Joystick",)
    with pytest.raises(DriverConfigError, match=r"daemon.yaml: e2e: unknown key"):
        ReceiverConfig.from_mapping({"e2e": {"resync": 3}}, "daemon.yaml")
    with pytest.raises(DriverConfigError, match=r"unknown key.*'simulaton'"):
        ReceiverConfig.from_mapping({"simulaton": True})
    with pytest.raises(DriverConfigError, match="poll_timeout_s"):
        ReceiverConfig(poll_timeout_s=0)
    with pytest.raises(DriverConfigError, match="max_consecutive_errors"):
        ReceiverConfig(max_consecutive_errors=0)
    with pytest.raises(DriverConfigError, match="unknown message"):
        Receiver(VirtualBus(unique_channel()), ReceiverConfig(messages=("Nope",)))


def test_snapshot_is_consistent_while_frames_stream(pair):
    """Readers never see a half-updated store: counts only grow, values stay valid."""
    tx, rx = pair
    writer = FrameWriter(tx)
    stop = threading.Event()

    def pump():
        x = 0
        while not stop.is_set():
            writer.send(Joystick(x=x % 101, y=-(x % 101), enable=True, profile=False))
            x += 1

    with Receiver(rx) as receiver:
        thread = threading.Thread(target=pump)
        thread.start()
        try:
            last = 0
            for _ in range(200):
                snap = receiver.snapshot()
                assert snap.accepted_total >= last
                last = snap.accepted_total
                if snap.joystick is not None:
                    j = must(snap.joystick).value
                    assert j.y == -j.x
        finally:
            stop.set()
            thread.join()
    assert isinstance(example_value("SimClock"), SimClock)
