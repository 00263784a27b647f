"""The real-SocketCAN tier: needs a ``vcan0`` (the VM started by ``.ci/vcan`` brings it up)."""

from __future__ import annotations

import os
import socket

import pytest

CHANNEL = os.environ.get("PARETOCHAIR_VCAN", "vcan0")


def _vcan_available() -> bool:
    if not hasattr(socket, "AF_CAN"):
        return False
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind((CHANNEL,))
    except OSError:
        return False
    return True


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        item.add_marker(pytest.mark.vcan)


@pytest.fixture(scope="session")
def vcan_channel() -> str:
    """The vcan interface name; fails (never skips) when the tier was asked to run without one."""
    if not _vcan_available():
        pytest.fail(f"no usable SocketCAN interface {CHANNEL!r}: run the tier through .ci/vcan")
    return CHANNEL
