"""python-can on a real SocketCAN vcan0: frames cross between two sockets intact."""

from __future__ import annotations

import can


def test_frames_cross_between_two_sockets(vcan_channel):
    with (
        can.Bus(interface="socketcan", channel=vcan_channel) as tx,
        can.Bus(interface="socketcan", channel=vcan_channel) as rx,
    ):
        for i in range(50):
            tx.send(can.Message(arbitration_id=0x100 + i, data=[i, 255 - i], is_extended_id=False))
        got: list[can.Message] = []
        while len(got) < 50:
            msg = rx.recv(timeout=2.0)
            assert msg is not None, f"only {len(got)} of 50 frames arrived"
            got.append(msg)
    assert [m.arbitration_id for m in got] == [0x100 + i for i in range(50)]
    assert all(bytes(m.data) == bytes([i, 255 - i]) for i, m in enumerate(got))
