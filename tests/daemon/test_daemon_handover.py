"""The control loop never waits on Zenoh (issue 10): an in-process daemon with its Zenoh
link, over the simulated chair at ``max`` speed (the simulator steps only as fast as the
daemon ticks), while a paused thread holds every lock the Zenoh side has.

The loop's progress is read from the loop (its tick counter and the status it builds),
never from wall-clock durations; the wall clock only bounds how long a failing test
waits.
"""

from __future__ import annotations

import json
import math
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from paretochair.daemon.audit import read_audit
from paretochair.daemon.commands.run import SignalThread
from paretochair.daemon.commands.run import _daemon_handlers as daemon_handlers
from paretochair.daemon.config import LoadedConfig, load_config
from paretochair.daemon.contract import StatusPayload
from paretochair.daemon.remote import RemoteLink
from paretochair.daemon.service import Daemon
from paretochair.daemon.simulation import InProcessChair
from paretochair.sim.hil import HilConfig
from paretochair.sim.world import load_world

from .rig import Rig, chair_of, close, write_config
from .zenoh_helpers import free_port, loopback, plain_config

#: Ticks the loop must run while everything is held (1 s of simulated time).
TICKS = 50
#: Wall seconds a failing test waits at most.
PATIENCE = 60.0
TARGET = {"laps": 0.7, "power_per_lap": 0.3}

_LOCK_TYPES = (type(threading.Lock()), type(threading.RLock()), threading.Condition)


def _in_process(path: Path, **daemon: Any) -> Rig:
    """The daemon of config ``path`` (with ``daemon``'s arguments) over the simulated
    shuttle-run chair at ``max`` speed, the e-stop reset at 0.3 s."""
    world = load_world("shuttle-run")
    chair = InProcessChair(world, HilConfig(joystick="none", speed=math.inf), 0.02)
    try:
        d = Daemon(load_config(path), bus=chair.daemon_bus(), simulation=True, **daemon)
    except BaseException:
        chair.close()
        raise
    r = Rig(chair, d)
    r.at(0.3, lambda: chair.node.hold_estop_reset(0.3), "reset key")
    return r


@pytest.fixture
def remote_rig(tmp_path: Path) -> Iterator[tuple[Rig, RemoteLink, str]]:
    endpoint = loopback(free_port())
    world = load_world("shuttle-run")
    path = write_config(tmp_path, chair=chair_of(world), zenoh={"listen": [endpoint]})
    r = _in_process(path, remote=True)
    daemon = r.daemon
    try:
        r.run(1.0)
        link = _wait(lambda: daemon.link, "the Zenoh link to open")
        yield r, link, endpoint
    finally:
        close(r)


def _wait(get: Callable[[], Any], what: str) -> Any:
    deadline = time.monotonic() + PATIENCE
    while time.monotonic() < deadline:
        value = get()
        if value:
            return value
        time.sleep(0.01)
    raise AssertionError(f"gave up waiting for {what}")


def _locks(*owners: object) -> list[Any]:
    """Every lock, RLock and Condition in the owners' attributes (a Condition over a
    lock already found is that lock: taking it twice would deadlock the taker)."""
    found: list[Any] = []
    for owner in owners:
        for value in getattr(owner, "__dict__", {}).values():
            lock = getattr(value, "_lock") if isinstance(value, threading.Condition) else value  # noqa: B009
            if isinstance(lock, _LOCK_TYPES) and not any(lock is f for f in found):
                found.append(lock)
    return found


def test_the_loop_ticks_on_while_a_paused_thread_holds_every_lock_of_the_zenoh_side(
    remote_rig: tuple[Rig, RemoteLink, str],
) -> None:
    r, link, endpoint = remote_rig
    daemon = r.daemon
    port = daemon.port
    audit = daemon.audit
    locks = _locks(port, daemon.requests, link, link._mailbox, link._slot, audit)
    assert port._gate in locks  # what a worker holds while it checks a preference
    assert link._mailbox._lock in locks  # what Zenoh's callbacks and the rx worker hold
    held, release = threading.Event(), threading.Event()

    def paused_worker() -> None:
        # A Zenoh worker descheduled at the worst moment: holding all it could hold.
        for lock in locks:
            lock.acquire()
        held.set()
        release.wait(PATIENCE)
        for lock in reversed(locks):
            lock.release()

    worker = threading.Thread(target=paused_worker, daemon=True)
    worker.start()
    try:
        assert held.wait(PATIENCE)
        with zenoh.open(plain_config(endpoint)) as app:
            # Zenoh's own callback threads now block in the mailbox (a slow subscriber).
            for i in range(20):
                app.put(f"paretochair/{port.chair_id}/preference/alice", b'{"x": %d}' % i)
            start = daemon.loop.ticks
            _wait(lambda: daemon.loop.ticks >= start + TICKS, f"{TICKS} ticks")
            # ... and every one of them was folded into a fresh status for the callers
            status: StatusPayload = _wait(
                lambda: (s := port.view.status) is not None and s.ticks >= start + TICKS and s,
                "a status built after those ticks",
            )
            assert status.ticks >= start + TICKS
        assert worker.is_alive()  # all of it while the worker still held everything
    finally:
        release.set()
        worker.join(PATIENCE)
    # Released, the link serves again: a preference comes into force.
    with zenoh.open(plain_config(endpoint)) as app:
        app.put(
            f"paretochair/{port.chair_id}/preference/alice",
            json.dumps({"target": TARGET, "request_id": "after"}),
        )
        done = _wait(
            lambda: (
                (s := port.view.status) is not None
                and s.last_request is not None
                and s.last_request.request_id == "after"
                and s.target == TARGET
                and s
            ),
            "the preference after the release",
        )
    assert done.last_request is not None
    assert done.last_request.accepted
    assert done.rejected >= 1  # the malformed ones held up in the mailbox were refused


def test_sigterm_during_a_slow_reload_stops_the_chair_without_waiting_for_it(
    tmp_path: Path,
) -> None:
    # Real signals through paretochair run's signal thread; the reload's reading of the
    # files is held until the chair has stopped (a slow disk, a huge set file).
    world = load_world("shuttle-run")
    path = write_config(tmp_path, chair=chair_of(world))
    reading, finish = threading.Event(), threading.Event()

    def slow_config() -> LoadedConfig:
        reading.set()
        finish.wait(PATIENCE)
        return load_config(path)

    r = _in_process(path, reload_config=slow_config)
    daemon = r.daemon
    try:
        with SignalThread() as signals:
            signals.handle(daemon_handlers(daemon))
            r.run(1.0)
            os.kill(os.getpid(), signal.SIGHUP)
            assert reading.wait(PATIENCE)  # the reload is reading its files
            before = daemon.loop.ticks
            os.kill(os.getpid(), signal.SIGTERM)
            _wait(daemon.loop.done.is_set, "the loop to stop")
            stopped_while_reading = not finish.is_set()
            ticks = daemon.loop.ticks - before
            finish.set()
        assert stopped_while_reading
        # At standstill already: the hold ramp is done at once, then the three final holds.
        assert ticks <= 5
        assert daemon.loop.controller.envelope.at_standstill()
        _wait(
            lambda: any(e == "reload" and f.get("stage") == "abandoned" for e, f in _audit(daemon)),
            "the reload to be abandoned",
        )
        assert daemon.reloads == 0
    finally:
        finish.set()
        close(r)


def _audit(daemon: Daemon) -> list[tuple[str, dict[str, Any]]]:
    audit = daemon._own_audit
    assert audit is not None
    audit.flush()
    return [(rec.event, dict(rec.fields)) for rec in read_audit(audit.path).records]
