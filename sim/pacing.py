"""Real-time pacing of simulation steps: drift-free deadlines on the monotonic clock.

Step k is due at ``t0 + k * period`` — deadlines are computed from the start, never
from the previous wake-up, so sleeping late once does not shift every later step (no
drift). The pacer records how late each step actually started (*lateness*: wake-up
time minus deadline) and counts *overruns*: steps whose deadline had already passed
when the previous step's work finished, so there was nothing to sleep. Overrun steps
run back to back until the schedule is caught up; a pacer that falls more than
``max_lag`` periods behind gives up on catching up (*resync*: the schedule restarts from
now, the missed periods are counted as skipped), because bursting dozens of steps to
catch up would flood the bus — the simulation then runs behind the wall clock.

Sleeping uses ``threading.Event.wait`` so that a stop request (a signal turned into an
event) ends the wait at once. On this machine a wake-up is typically 0.1-0.3 ms late
(``bench/bench_hil.py``).
"""

from __future__ import annotations

import math
import threading
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .errors import SimError

Clock = Callable[[], float]
Sleeper = Callable[[float, threading.Event | None], None]


def _sleep(seconds: float, stop: threading.Event | None) -> None:
    if stop is None:
        time.sleep(seconds)
    else:
        stop.wait(seconds)


@dataclass(frozen=True)
class PacingStats:
    """How well the pacer kept its deadlines."""

    period: float
    """Wall-clock seconds per step."""
    steps: int
    """Steps paced."""
    overruns: int
    """Steps whose deadline had passed before the pacer was asked to wait for it."""
    resyncs: int
    """Times the pacer fell more than ``max_lag`` periods behind and restarted its schedule."""
    skipped: int
    """Periods given up by the resyncs."""
    lateness_p50: float
    """Median lateness (start of a step minus its deadline), s."""
    lateness_p99: float
    """99th percentile of the lateness, s."""
    lateness_max: float
    """Largest lateness, s."""


class StepPacer:
    """Waits for each step's deadline (see the module docstring).

    Args:
        period: Wall-clock seconds per step (> 0).
        max_lag: Periods behind schedule after which the pacer resyncs.
        clock: The monotonic clock (tests pass their own).
        sleep: ``sleep(seconds, stop)`` (tests pass their own); the default waits on
            ``stop`` so a stop request ends the wait.
        history: Lateness samples kept for the statistics (the most recent ones).
    """

    def __init__(
        self,
        period: float,
        *,
        max_lag: int = 10,
        clock: Clock = time.monotonic,
        sleep: Sleeper = _sleep,
        history: int = 1_000_000,
    ) -> None:
        if not (math.isfinite(period) and period > 0):
            raise SimError(f"StepPacer: period must be finite and > 0, got {period!r}")
        if max_lag < 1:
            raise SimError(f"StepPacer: max_lag must be >= 1 period, got {max_lag!r}")
        self.period = period
        self._max_lag = max_lag
        self._clock = clock
        self._sleep = sleep
        self._history = history
        self._t0: float | None = None
        self._k = 0
        self._late: array[float] = array("d")
        self.steps = 0
        self.overruns = 0
        self.resyncs = 0
        self.skipped = 0

    def start(self) -> None:
        """Start the schedule now: step 1 is due one period from now."""
        self._t0 = self._clock()
        self._k = 0

    def wait(self, stop: threading.Event | None = None) -> bool:
        """Wait for the next step's deadline.

        Returns:
            False if ``stop`` was set (before or during the wait), True when the step is due.
        """
        if self._t0 is None:
            self.start()
        t0 = self._t0 if self._t0 is not None else 0.0
        self._k += 1
        deadline = t0 + self._k * self.period
        now = self._clock()
        if now > deadline:
            self.overruns += 1
        while now < deadline:
            if stop is not None and stop.is_set():
                return False
            self._sleep(deadline - now, stop)
            now = self._clock()
        if stop is not None and stop.is_set():
            return False
        late = now - deadline
        if late > self._max_lag * self.period:
            missed = math.floor(late / self.period)
            self.resyncs += 1
            self.skipped += missed
            self._t0 = now - self._k * self.period
        self.steps += 1
        if len(self._late) >= self._history:
            del self._late[: self._history // 2]
        self._late.append(late)
        return True

    def stats(self) -> PacingStats:
        """The statistics so far."""
        late = np.frombuffer(self._late, dtype=np.float64) if self._late else np.zeros(1)
        p50, p99 = np.percentile(late, [50, 99]).tolist()
        return PacingStats(
            period=self.period,
            steps=self.steps,
            overruns=self.overruns,
            resyncs=self.resyncs,
            skipped=self.skipped,
            lateness_p50=float(p50),
            lateness_p99=float(p99),
            lateness_max=float(late.max()),
        )
