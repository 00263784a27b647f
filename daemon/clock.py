"""When the control loop ticks: on the monotonic clock, or on the simulator's clock frames.

A :class:`Ticker` yields the due time of each command tick on the *control clock* — the
clock the receiver stamps frames with, so that ``now - stamp`` is an age:

- :class:`MonotonicTicker` — the chair. Tick k is due at ``t0 + k·period`` on
  ``time.monotonic()`` (deadlines from the start, so a late wake-up does not shift the
  later ones); a tick more than a period late is skipped and counted.
- :class:`SimTicker` — simulated time, like ROS's ``use_sim_time``. The simulator is the
  time master: its ``SimClock`` frames carry the simulated time, the receiver stamps every
  frame with the newest one (:meth:`SimTicker.clock`), and tick k runs when a clock frame
  at or after ``k·period`` has arrived (the first tick: the first due time at or after the
  first clock frame it is fed). The simulator never waits for the daemon; a tick
  it has already overtaken by more than a period is skipped and counted.

Both measure how late the command of a tick went out (:meth:`Ticker.lateness`) on the
same clock: wall seconds on the chair, simulated seconds in a simulation.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Protocol


class Ticker(Protocol):
    """The source of command ticks."""

    period: float
    """Command period, s."""
    skipped: int
    """Ticks given up because they were more than a period late."""

    def clock(self) -> float:
        """The control clock now, s."""
        ...

    def wait_next(self, stop: threading.Event, timeout: float | None = None) -> float | None:
        """Block until the next tick is due; its due time, or None once ``stop`` is set.

        With ``timeout`` (wall seconds), also None when no tick fell due within it: the
        stop sequence must end even when the clock that drives it has stopped.
        """
        ...

    def lateness(self, due: float) -> float:
        """How late, now, the work of the tick due at ``due`` is, s."""
        ...


class MonotonicTicker:
    """Ticks on ``time.monotonic()`` (see the module docstring)."""

    def __init__(self, period: float) -> None:
        """Tick every ``period`` seconds, starting now."""
        self.period = period
        self.skipped = 0
        self._t0 = time.monotonic()
        self._k = 0

    def clock(self) -> float:
        """``time.monotonic()``."""
        return time.monotonic()

    @property
    def start(self) -> float:
        """Monotonic time of tick 0."""
        return self._t0

    def wait_next(self, stop: threading.Event, timeout: float | None = None) -> float | None:
        """Sleep until the next due time (interrupted by ``stop``, bounded by ``timeout``)."""
        due = self._t0 + self._k * self.period
        now = time.monotonic()
        if now - due > self.period:
            missed = math.floor((now - due) / self.period)
            self.skipped += missed
            self._k += missed
            due = self._t0 + self._k * self.period
        wait = due - now
        if timeout is not None and wait > timeout:
            stop.wait(timeout)  # the tick stays due: the next call waits for it again
            return None
        self._k += 1
        if wait > 0 and stop.wait(wait):
            return None
        return None if stop.is_set() else due

    def lateness(self, due: float) -> float:
        """Monotonic now minus ``due``."""
        return time.monotonic() - due


class SimTicker:
    """Ticks on the simulator's clock frames (see the module docstring).

    Feed it every accepted ``SimClock`` value with :meth:`advance` (the receiver's
    ``on_accept`` callback does, from the reader thread).
    """

    def __init__(self, period: float, *, stall_timeout: float = 1.0) -> None:
        """Tick every ``period`` simulated seconds.

        Args:
            period: Command period, simulated s.
            stall_timeout: Wall seconds :meth:`wait_next` waits for a clock frame before it
                re-checks ``stop`` (it keeps waiting: a frozen simulator is a stale one).
        """
        self.period = period
        self.skipped = 0
        self._cond = threading.Condition()
        self._time: float | None = None
        self._k = 0
        self._stall = stall_timeout

    def clock(self) -> float:
        """The newest simulated time received (0 before the first clock frame)."""
        t = self._time
        return 0.0 if t is None else t

    def advance(self, sim_time: float) -> None:
        """A clock frame carrying ``sim_time`` arrived."""
        with self._cond:
            if self._time is None:
                # tick 0 is the first due time at or after the first clock frame it is
                # fed, as the monotonic ticker's is "now": the receiver takes a few clock
                # frames to synchronise its E2E state before it accepts one, and a tick
                # due before the daemon could trust any frame would start it with a miss
                self._k = max(self._k, math.ceil(sim_time / self.period - 1e-9))
            if self._time is None or sim_time > self._time:
                self._time = sim_time
                self._cond.notify_all()

    def wait_next(self, stop: threading.Event, timeout: float | None = None) -> float | None:
        """Block until the clock reaches the next due time (or ``timeout`` wall seconds)."""
        give_up = math.inf if timeout is None else time.monotonic() + timeout
        with self._cond:
            while True:
                if stop.is_set():
                    return None
                now = self._time
                if now is not None:
                    due = self._k * self.period
                    if now >= due - 1e-9:
                        if now - due > self.period + 1e-9:
                            missed = math.floor((now - due) / self.period + 1e-9)
                            self.skipped += missed
                            self._k += missed
                            due = self._k * self.period
                        self._k += 1
                        return due
                left = give_up - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(min(self._stall, left))

    def lateness(self, due: float) -> float:
        """The newest simulated time minus ``due``."""
        return self.clock() - due

    def wake(self) -> None:
        """Wake a waiting :meth:`wait_next` (e.g. after setting its stop event)."""
        with self._cond:
            self._cond.notify_all()
