"""A flood from another process: shed before Python and in the mailbox, the loop unhurt.

The figures (offered, shed, reached the port, port-call and tick latency) are printed by
``bench/bench_remote.py``; here the counts must add up and the right preference must be
in force afterwards. The full 10 s run is the bench's; the test floods for 3 s.
"""

from __future__ import annotations

import json

import pytest
import zenoh

from paretochair.daemon.remote import RemoteLink
from paretochair.daemon.zenoh_config import ZenohSettings

from .memport import LoopThread, MemoryPort
from .zenoh_helpers import CHAIR, StatusCollector, free_port, loopback, plain_config, run_module

BEFORE = {"laps": 0.25, "power_per_lap": 0.75}
FINAL = {"laps": 0.9, "power_per_lap": 0.1}


def _flood(endpoint: str, *extra: str) -> dict[str, float]:
    done = run_module(
        "tests.daemon.zenoh_flood",
        "--connect",
        endpoint,
        "--chair",
        CHAIR,
        "--user",
        "alice",
        "--rate",
        "10000",
        "--seconds",
        "3",
        *extra,
    )
    assert done.returncode == 0, done.stderr
    result: dict[str, float] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


@pytest.mark.slow
@pytest.mark.parametrize("valid", [False, True], ids=["hostile-only", "with-valid"])
def test_a_flood_is_shed_and_the_last_valid_preference_is_in_force(valid):
    port_number = free_port()
    endpoint = loopback(port_number)
    port = MemoryPort(chair_id=CHAIR)
    with (
        LoopThread(port) as loop,
        RemoteLink(ZenohSettings(listen=[endpoint]), CHAIR, port) as link,
        zenoh.open(plain_config(endpoint)) as app,
    ):
        status = StatusCollector(app)
        app.put(
            f"paretochair/{CHAIR}/preference/bob",
            json.dumps({"target": BEFORE, "request_id": "before"}),
        )
        status.wait_for(lambda s: s["target"] == BEFORE)
        ticks_before = port.ticks
        extra = ["--valid", "--final", json.dumps({"target": FINAL, "request_id": "final"})]
        flood = _flood(endpoint, *(extra if valid else []))
        expected = FINAL if valid else BEFORE
        final = status.wait_for(
            lambda s: s["target"] == expected and s["rejected"] == link.stats().rejected
        )
        link.close()
        stats = link.stats()
    offered = flood["offered"]
    assert offered >= 20_000  # the flooder really flooded
    # Zenoh's downsampling let through only a small part; the mailbox shed some of that.
    assert stats.arrived < offered / 10
    processed = stats.rejected + stats.forwarded
    assert processed + stats.shed == stats.arrived
    assert port.shed == stats.shed
    assert port.rejected == stats.rejected
    assert final["rejected"] == stats.rejected
    assert port.ticks > ticks_before  # the loop kept ticking throughout
    assert len(loop.lateness) > 0
    if valid:
        assert final["last_request"]["request_id"] == "final"
    else:
        assert stats.forwarded == 1  # bob's request before the flood
        assert final["last_request"]["request_id"] == "before"
