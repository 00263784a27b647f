"""The web app's link to its chair, against a chair in another process: its states, the
status and front it hands on, and requests through it."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from typing import Any

import pytest

from paretochair.daemon.caregiver import ChairOfflineError, RequestRefusedError
from paretochair.daemon.contract import PreferencePayload
from paretochair.daemon.web.chair import ChairLink, LinkState
from paretochair.daemon.zenoh_config import ClientSettings

from ..memport import shipped_set
from ..zenoh_helpers import CHAIR, free_port, loopback
from .harness import EXCLUDED, EXCLUDED_TARGET, ChairHandle, pick

FAST = {"laps": 1.0, "power_per_lap": 0.0}


class Events:
    """What a link hands on, in order; each wait looks only after the previous match."""

    def __init__(self) -> None:
        self.items: list[tuple[str, Any]] = []
        self._cond = threading.Condition()
        self._cursor = 0

    def __call__(self, kind: str, data: str) -> None:
        with self._cond:
            self.items.append((kind, json.loads(data)))
            self._cond.notify_all()

    def wait_for(self, predicate: Callable[[str, Any], bool], timeout: float = 30.0) -> Any:
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for i in range(self._cursor, len(self.items)):
                    kind, data = self.items[i]
                    if predicate(kind, data):
                        self._cursor = i + 1
                        return data
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    got = [(k, d.get("state") if k == "link" else "") for k, d in self.items]
                    raise TimeoutError(f"no such event after #{self._cursor}; got {got}")
                self._cond.wait(remaining)

    def link(self, state: LinkState, timeout: float = 30.0) -> Any:
        return self.wait_for(lambda k, d: k == "link" and d["state"] == state, timeout)


def test_the_link_follows_the_chair_through_a_restart(tmp_path):
    endpoint = loopback(free_port())
    events = Events()
    settings = ClientSettings(connect=[endpoint], connect_timeout=1.0)
    with ChairLink(settings, CHAIR, "webapp", events, stale_after=1.0, retry=0.3) as link:
        # nothing listens yet: Zenoh down, and it keeps trying
        down = events.link(LinkState.UNREACHABLE)
        assert endpoint in down["message"]
        with pytest.raises(ChairOfflineError):
            link.apply(PreferencePayload(target=FAST, request_id="r1"), "alice", 1.0)
        chair = ChairHandle("memport", endpoint, tmp_path)
        try:
            chair.start()
            events.link(LinkState.ONLINE)
            front = events.wait_for(lambda k, d: k == "policies" and d is not None)
            status = events.wait_for(lambda k, d: k == "status")
            assert len(front["policies"]) == len(shipped_set()[0])
            assert not next(p for p in front["policies"] if p["index"] == EXCLUDED)["selectable"]
            assert status["chair_id"] == CHAIR
            snapshot = link.snapshot()
            assert snapshot["link"]["state"] == "online"
            assert snapshot["policies"]["set_id"] == status["set_id"]
            assert snapshot["trace"]
            # a request through the link, confirmed by the status; and one refused
            assert link.preview(FAST).selected == pick(FAST)
            done = link.apply(PreferencePayload(target=FAST, request_id="r2"), "alice", 5.0)
            assert done.status.policy == pick(FAST)
            assert done.request_id == "web/alice/r2"
            with pytest.raises(RequestRefusedError, match="clinician's limits"):
                link.apply(PreferencePayload(target=EXCLUDED_TARGET, request_id="r3"), "alice", 5.0)
            boot = status["boot_id"]
            # a daemon that has run for a while, so that its times are beyond the new one's
            old_end = events.wait_for(lambda k, d: k == "status" and d["time"] > 5.0)["time"]
            chair.kill()
            events.link(LinkState.UNREACHABLE)
            chair.start()
            events.link(LinkState.ONLINE)
            # the front is fetched again after a restart (the set may have changed) ...
            events.wait_for(lambda k, d: k == "policies" and d is not None)
            again = events.wait_for(lambda k, d: k == "status")
            assert again["boot_id"] != boot
            # ... and the speed trace starts anew (the old daemon's times ran further)
            trace = link.snapshot()["trace"]
            assert trace
            assert max(t for t, _ in trace) < old_end
        finally:
            chair.stop()
            chair.kill()
