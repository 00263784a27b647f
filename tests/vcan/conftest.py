"""The real-SocketCAN tier: needs a ``vcan0`` (the VM started by ``.ci/vcan`` brings it up)."""

from __future__ import annotations

import os
import socket
from typing import Any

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


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--long", action="store_true", help="tests/vcan: soak for 10 simulated minutes, not 2"
    )


def pytest_terminal_summary(terminalreporter: Any, exitstatus: int, config: pytest.Config) -> None:
    """The tier's report: tests run, faults injected, reaction times, frame counts."""
    from .system import REPORT  # noqa: PLC0415

    stats = terminalreporter.stats
    counts = {k: len(stats.get(k, [])) for k in ("passed", "failed", "error", "skipped")}
    terminalreporter.section("real SocketCAN tier report")
    terminalreporter.write_line(
        "tests run: " + ", ".join(f"{n} {k}" for k, n in counts.items() if n)
    )
    for line in REPORT.lines():
        terminalreporter.write_line(line)
