"""The service's pieces in one process: what a reload may change, the audit log's place,
the set swap at the control port, ``--zenoh-listen``'s check, the Zenoh link's fault, the
in-process chair's bus."""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

import pytest
from can.util import channel2int

from paretochair.daemon.cli import main
from paretochair.daemon.config import DaemonConfig, LoadedConfig
from paretochair.daemon.contract import ModePayload, PreferencePayload
from paretochair.daemon.inputs import ModeRequest, PreferenceRequest
from paretochair.daemon.loop import RequestQueue
from paretochair.daemon.policy_runner import PolicyRunner
from paretochair.daemon.port import DaemonPort
from paretochair.daemon.reload import RELOADABLE, reload_changes, restart_changes
from paretochair.daemon.remote import RemoteLink
from paretochair.daemon.service import SUPERSEDED, build_runner
from paretochair.daemon.simulation import InProcessChair
from paretochair.daemon.zenoh_config import DEFAULT_LISTEN, ZenohSettings
from paretochair.sim.hil import HilConfig
from paretochair.sim.world import load_world

from .memport import MemoryPort, shipped_set
from .rig import write_config
from .ticks import config, limits, timing
from .zenoh_helpers import free_port, loopback

TARGET = {"laps": 0.8, "power_per_lap": 0.2}


def _with(**changes: object) -> DaemonConfig:
    doc = config().model_dump(mode="json")
    for path, value in changes.items():
        node = doc
        *parents, name = path.split("__")
        for parent in parents:
            node = node[parent]
        node[name] = value
    return DaemonConfig.model_validate_json(json.dumps(doc))


def test_a_reload_may_change_the_set_the_selector_and_the_limits_only():
    running = config()
    new = _with(pareto_set="other.json", selector="asf", limits="other-limits.yaml")
    assert restart_changes(running, new) == []
    assert reload_changes(running, new) == ["limits", "pareto_set", "selector"]
    moved = _with(
        envelope__v_max=0.5,
        chair__footprint={"rectangle": {"length": 1.0, "width": 0.6}},
        bus__channel="can1",
        zenoh__listen=["tcp/127.0.0.1:7448"],
        chair_id="other",
        modes__presets=[],
    )
    assert restart_changes(running, moved) == [
        "bus.channel",
        "chair.footprint.circle",
        "chair.footprint.rectangle",
        "chair_id",
        "envelope.v_max",
        "modes.presets",
        "zenoh.listen",
    ]
    assert set(RELOADABLE) == {"limits", "pareto_set", "set_key", "selector"}


def test_the_audit_log_goes_to_systemds_logs_directory_else_to_the_state_directory(tmp_path):
    loaded = LoadedConfig(config(), tmp_path / "paretochair.yaml")
    assert loaded.audit_path({}) == Path("/var/lib/paretochair/audit.jsonl")
    logs = {"LOGS_DIRECTORY": "/var/log/paretochair:/var/log/other"}
    assert loaded.audit_path(logs) == Path("/var/log/paretochair/audit.jsonl")
    mine = LoadedConfig(
        DaemonConfig.model_validate({"limits": "l.yaml", "audit": {"path": "/srv/a.jsonl"}}),
        None,
    )
    assert mine.audit_path(logs) == Path("/srv/a.jsonl")


def test_the_default_zenoh_session_listens_on_loopback_only():
    assert config().zenoh.listen == [DEFAULT_LISTEN] == ["tcp/127.0.0.1:7447"]
    assert config().zenoh.mode == "peer"


def test_zenoh_listen_beyond_loopback_is_refused_by_the_command_line(tmp_path, capsys):
    path = write_config(tmp_path)
    code = main(["run", "--config", str(path), "--zenoh-listen", "tcp/0.0.0.0:7447"])
    assert code == 1
    err = capsys.readouterr().err
    assert "--zenoh-listen" in err
    assert "needs TLS, authentication and an ACL; missing: tls, auth, acl" in err


class Audit:
    def __init__(self) -> None:
        self.events: list[tuple[str, dict[str, Any]]] = []

    def record(self, event: str, /, **fields: Any) -> None:
        self.events.append((event, fields))


def _port() -> tuple[DaemonPort, RequestQueue, list[PolicyRunner | None], Audit]:
    pset, set_id = shipped_set()
    cfg = config()
    runner = build_runner(pset, set_id, cfg, limits(), timing(cfg))
    holder: list[PolicyRunner | None] = [runner]
    requests = RequestQueue()
    audit = Audit()
    port = DaemonPort("c42", requests, lambda: holder[0], "nearest", audit)
    return port, requests, holder, audit


@pytest.mark.safety("SR-RELOAD-01")
def test_a_set_swap_refuses_every_preference_checked_against_the_old_set():
    port, requests, holder, audit = _port()
    old_set = shipped_set()[1]
    assert port.request_preference(
        "alice", PreferencePayload(target=TARGET, request_id="queued", set_id=old_set), "t"
    ).accepted
    assert port.request_mode("bob", ModePayload(mode="standby", request_id="m"), "t").accepted
    pending = PreferenceRequest("carol", "pending", tuple(sorted(TARGET.items())), "t")

    def swap() -> PreferenceRequest:
        holder[0] = None  # the new "set": none
        return pending  # the old set's preference waiting for its dwell

    assert port.swap_set(swap, SUPERSEDED)
    left = requests.drain()
    assert [type(r) for r in left] == [ModeRequest]  # mode requests stay queued
    after = port.request_preference(
        "alice", PreferencePayload(target=TARGET, request_id="late", set_id=old_set), "t"
    )
    assert not after.accepted  # checked against the set in force now
    refused = [
        (f["request_id"], f["reason"])
        for e, f in audit.events
        if e == "preference_applied" and f["accepted"] is False
    ]
    assert refused == [("pending", SUPERSEDED), ("queued", SUPERSEDED)]


def test_a_set_swap_never_waits_for_a_preference_being_checked():
    port, _, _, _ = _port()
    port._gate.acquire()  # a Zenoh thread between its check and its queueing
    try:
        ran = threading.Event()

        def swap() -> None:
            ran.set()

        assert port.swap_set(swap, SUPERSEDED) is False
        assert not ran.is_set()
    finally:
        port._gate.release()


def test_the_in_process_chairs_channel_is_no_channel_number():
    # python-can's log writers read trailing digits as the channel number (16 bits in BLF)
    chair = InProcessChair(load_world("shuttle-run"), HilConfig(), 0.02)
    try:
        assert channel2int(chair.channel) is None
    finally:
        chair.close()


def test_the_link_reports_a_session_zenoh_closed_as_its_fault():
    port = MemoryPort(chair_id="c42")
    link = RemoteLink(ZenohSettings(listen=[loopback(free_port())]), "c42", port)
    assert link.fault() == "the Zenoh session is not open"
    with link:
        assert link.fault() is None
        session = link.session
        assert session is not None
        session.close()  # as if Zenoh had given up on it
        assert link.fault() == "Zenoh closed the session"
    assert link.fault() == "the Zenoh link is closed"
