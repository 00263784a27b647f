"""What E2E alone lets through: an attacker on vcan0 with the authenticated profile off.

The simulated chair (``paretochair sim run``) and an attacker (``tests.vcan.attacker``)
as processes on the bus, no daemon: the attacker continues the alive counters it sees and
computes the CRCs (neither is a secret), and the motor controller takes its commands for
the daemon's. This is the documented limit of the plain profile (issue I's reason); the
authenticated module (``test_system_vcan``) shows the same attack refused.
"""

from __future__ import annotations

import json
import math
import statistics
import sys
from collections.abc import Iterator

import pytest

from .system import REPORT, START, Options, Process, System, calibrate, start_system

V = 0.3


@pytest.fixture(scope="module")
def system(vcan_channel: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    options = Options(auth=False, daemon=False, caregiver=False)
    s = start_system(vcan_channel, tmp_path_factory.mktemp("e2e"), calibrate(), options)
    try:
        yield s
    finally:
        s.close()


def test_forged_commands_with_the_right_counters_drive_the_chair(system):
    start = system.wait(0.5)
    before = system.sim_status()
    attacker = Process(
        "attacker-e2e",
        [sys.executable, "-m", "tests.vcan.attacker", "--channel", system.channel,
         "--seconds", str(max(3.0, 2.0 / system.speed)), "--v", str(V)],
        system.directory,
        stdin=False,
    )  # fmt: skip
    system.extra.append(attacker)
    sent = json.loads(attacker.expect(lambda s: s.startswith("{"), START))["sent"]
    after = system.sim_status()
    accepted = after["commands_received"] - before["commands_received"]
    odometry = [v for _, v in system.odometry(start, math.inf)]
    # E2E alone: the forgeries are trusted and the chair drives at the forged speed
    assert accepted > 10
    assert max(odometry) == pytest.approx(V, abs=0.01)
    REPORT.fault(f"attacker (plain E2E only): {sent}")
    REPORT.notes.append(
        f"attacker, plain E2E: {accepted} of {sent['VelocityCommand']} forged commands "
        f"accepted by the motor controller; chair drove at median "
        f"{statistics.median(odometry):.2f} m/s (max {max(odometry):.2f})"
    )
