"""A flood of the real daemon from another process: 10,000 messages/s for 10 s at
``--sim-speed 1`` (issue 10). Zenoh sheds most before Python, the link's mailbox most of
the rest; the last valid preference ends in force and the chair was commanded throughout.

How late the commands reach the chair is measured and printed, not asserted: per 20 ms
tick, from the clock frame that made it due (stamped by the simulator right after sending
it) to its command frame (stamped by the bus as the daemon sends it), during the flood and
during an idle control stretch of the same length just before it. The issue's claim, no
command more than 5 ms late, does not hold yet on this 2-core machine: a clean CI run had
0 of 500 late in the control and 2 of 500 in the flood (max 5.60 ms) — issue #10 stays
open on it, and ``bench/bench_service.py`` reports the same figures with a verdict.
"""

from __future__ import annotations

import statistics

import pytest

from .daemon_proc import DEADLINE, FINAL, CommandTiming, flood_the_daemon, late


def _figures(t: CommandTiming) -> str:
    worst = max(t.lateness, default=0.0) * 1e3
    return f"{late(t)} of {t.ticks} ticks later than {DEADLINE * 1e3:.0f} ms (max {worst:.2f} ms)"


@pytest.mark.slow
def test_a_flood_is_shed_and_leaves_the_last_valid_preference_in_force(tmp_path, capsys):
    figures = flood_the_daemon(tmp_path, rate=10_000, seconds=10, baseline=10)
    t = figures.timing
    with capsys.disabled():
        print(
            f"\nflood: offered {figures.offered} in {figures.seconds:.1f} s, reached the "
            f"daemon {figures.reached_python}, shed {figures.shed}, refused {figures.refused}, "
            f"reached the port {figures.reached_port} (longest port call "
            f"{figures.max_port_call * 1e3:.2f} ms); ticks {figures.ticks}, the daemon's "
            f"deadline misses {figures.daemon_misses}; at the chair: {t.commands} commands "
            f"for {t.ticks} ticks, {figures.late} later than {DEADLINE * 1e3:.0f} ms or "
            f"missing, lateness median {statistics.median(t.lateness) * 1e3:.2f} ms, "
            f"max {max(t.lateness) * 1e3:.2f} ms, longest gap {t.max_gap * 1e3:.1f} ms"
        )
    assert figures.offered >= 50_000  # the flooder really flooded
    assert figures.final["target"] == FINAL
    assert figures.final["last_request"]["accepted"] is True
    assert figures.reached_python < figures.offered / 20  # shed before Python
    assert figures.refused > 0  # both kinds got through
    assert figures.reached_port > 0
    # The motor controller never had to brake on its own: no 200 ms without a command.
    assert "command timeouts 0" in figures.output
    assert t.ticks > 0
    assert t.commands > 0
    idle = figures.idle
    assert idle is not None
    assert idle.ticks > 0
    with capsys.disabled():
        print(f"\nflood: {_figures(t)}; idle control: {_figures(idle)}")
