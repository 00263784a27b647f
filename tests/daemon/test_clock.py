"""The tickers: the wall-clock bound on a wait, on both clocks."""

from __future__ import annotations

import threading
import time

from paretochair.daemon.clock import MonotonicTicker, SimTicker


def test_a_sim_ticker_whose_clock_stalls_gives_up_after_the_timeout_and_keeps_the_tick():
    ticker = SimTicker(0.02, stall_timeout=0.05)
    ticker.advance(0.0)
    never = threading.Event()
    assert ticker.wait_next(never, 0.2) == 0.0
    started = time.monotonic()
    assert ticker.wait_next(never, 0.2) is None  # no clock frame reaches 0.02 s
    assert time.monotonic() - started >= 0.2  # it waited its timeout, then gave up
    ticker.advance(0.02)
    assert ticker.wait_next(never, 0.2) == 0.02  # the tick it gave up on is still due
    assert ticker.skipped == 0


def test_a_sim_ticker_wakes_for_a_clock_frame_within_its_timeout():
    ticker = SimTicker(0.02)
    ticker.advance(0.0)
    never = threading.Event()
    ticker.wait_next(never)
    timer = threading.Timer(0.1, ticker.advance, (0.021,))
    timer.start()
    try:
        assert ticker.wait_next(never, 5.0) == 0.02
    finally:
        timer.cancel()


def test_a_monotonic_ticker_longer_than_its_timeout_returns_none_and_keeps_the_tick():
    ticker = MonotonicTicker(0.5)
    never = threading.Event()
    assert ticker.wait_next(never) == ticker.start
    assert ticker.wait_next(never, 0.05) is None  # the full wait would return the tick
    assert ticker.wait_next(never, 1.0) == ticker.start + 0.5
    assert ticker.skipped == 0


def test_a_stop_request_still_interrupts_a_bounded_wait():
    ticker = SimTicker(0.02)
    stop = threading.Event()
    stop.set()
    assert ticker.wait_next(stop, 5.0) is None


def test_a_sim_ticker_starts_at_the_first_clock_frame_it_is_fed_not_at_zero():
    # the receiver accepts clock frames only once its E2E state is synchronised: a tick
    # due at 0 s would go out late by however long that took, a miss at every start
    ticker = SimTicker(0.02)
    ticker.advance(0.05)
    never = threading.Event()
    assert ticker.wait_next(never, 1.0) is None  # 0.06 s is the first due time
    ticker.advance(0.06)
    assert ticker.wait_next(never, 1.0) == 0.06
    assert ticker.lateness(0.06) == 0.0
    assert ticker.skipped == 0
