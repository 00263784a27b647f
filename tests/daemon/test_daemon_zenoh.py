"""The Zenoh contract against the real daemon process, from a plain zenoh session.

One daemon (``paretochair run --sim shuttle-run --sim-speed 1 --zenoh-listen
tcp/127.0.0.1:PORT --chair-id c42``, the shipped set, one policy excluded by the
clinician's limits) serves the whole module; its last test stops it with SIGTERM and
reads the audit log the run left.
"""

from __future__ import annotations

import itertools
import json
import os
import queue
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from paretochair.daemon.caregiver import EXIT_OK, EXIT_REFUSED
from paretochair.daemon.contract import MAX_PAYLOAD_BYTES, PoliciesReply, StatusPayload
from paretochair.daemon.service import MANUAL_ONLY
from paretochair.policies.selector import get_selector, validate_preference

from .daemon_proc import DaemonProcess, daemon_process
from .memport import shipped_set
from .rig import FRUGAL_TARGET, LIMITS, PRESETS_FRUGAL_EXCLUDED
from .zenoh_helpers import (
    CHAIR,
    StatusCollector,
    caregiver_cli,
    nobody_else_speaks_as_the_chair,
    plain_config,
)

PREF = f"paretochair/{CHAIR}/preference/alice"
MODE = f"paretochair/{CHAIR}/mode/alice"
#: The target whose policy the chair's limits exclude.
EXCLUDED_TARGET = FRUGAL_TARGET
STATUS_KEYS = {
    "contract", "chair_id", "seq", "boot_id", "time", "set_id", "mode", "policy", "target",
    "last_request", "v", "omega", "stop_reason", "stop_reasons", "limited_by", "faults",
    "battery", "rejected", "shed", "last_rejected", "ticks", "deadline_misses",
}  # fmt: skip


def pick(target: dict[str, float]) -> int:
    pset, _ = shipped_set()
    return get_selector("nearest").select(pset, validate_preference(pset, target)).index


EXCLUDED = pick(EXCLUDED_TARGET)


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    pset, set_id = shipped_set()
    allowed = [i for i in range(len(pset)) if i != EXCLUDED]
    limits = {**LIMITS, "policies": {"set_sha256": set_id, "allowed": allowed}}
    # A high request rate: these tests send messages in quick succession on purpose.
    zenoh_settings = {"request_rate": 1000.0}
    with daemon_process(
        tmp_path_factory.mktemp("daemon-zenoh"),
        limits=limits,
        zenoh=zenoh_settings,
        modes={"presets": PRESETS_FRUGAL_EXCLUDED},
    ) as proc:
        yield proc


@pytest.fixture
def app(daemon: DaemonProcess) -> Iterator[tuple[zenoh.Session, StatusCollector]]:
    with zenoh.open(plain_config(daemon.endpoint)) as session:
        collector = StatusCollector(session)
        collector.next(timeout=30)  # the daemon is up and publishing to us
        yield session, collector


def _put(session: zenoh.Session, key: str, body: dict[str, Any] | bytes) -> None:
    session.put(key, body if isinstance(body, bytes) else json.dumps(body).encode())


def _request(status: dict[str, Any], request_id: str) -> bool:
    return (status["last_request"] or {}).get("request_id") == request_id


# --------------------------------------------------------------------------- status


def test_the_status_has_every_field_of_the_contract_and_comes_at_2_hz_or_more(daemon, app):
    _, statuses = app
    first = statuses.wait_for(lambda s: "estop_latched" not in s["faults"])  # reset at 0.3 s
    window = [first]
    while window[-1]["time"] - first["time"] < 3.0:  # three seconds of the daemon's clock
        window.append(statuses.next())
    for status in window:
        assert set(status) >= STATUS_KEYS
        StatusPayload.model_validate(status)  # the contract's schema, strictly
    assert len(window) >= 7  # >= 2 Hz over 3 s, both ends included
    assert all(b["seq"] > a["seq"] for a, b in itertools.pairwise(window))
    assert {s["boot_id"] for s in window} == {first["boot_id"]}, [
        (s["boot_id"], s["seq"], s["chair_id"]) for s in window
    ]
    assert all(b["ticks"] >= a["ticks"] for a, b in itertools.pairwise(window))
    assert window[-1]["ticks"] >= first["ticks"] + 100  # 3 s of 50 Hz ticks
    assert first["chair_id"] == CHAIR  # --chair-id overrides the config's chair_id
    assert first["set_id"] == shipped_set()[1]
    assert first["mode"] == "manual"
    # the battery frame is slow, and E2E accepts a sender only after its first frames:
    # at 0.3 s the battery may still be stale, 3 s later it is not
    assert window[-1]["battery"]["fresh"] is True
    assert window[-1]["faults"] == []
    assert isinstance(first["deadline_misses"], int)


def test_the_alive_token_is_held(daemon, app):
    session, _ = app
    replies = list(session.liveliness().get(f"paretochair/{CHAIR}/alive", timeout=5))
    assert [str(r.ok.key_expr) for r in replies if r.ok is not None] == [
        f"paretochair/{CHAIR}/alive"
    ]


def test_policies_lists_the_front_with_the_clinicians_exclusion(daemon, app):
    session, _ = app
    (reply,) = list(session.get(f"paretochair/{CHAIR}/policies", timeout=5))
    assert reply.ok is not None
    front = PoliciesReply.model_validate_json(reply.ok.payload.to_bytes())
    assert front.set_id == shipped_set()[1]
    assert [(o.name, o.sense) for o in front.objectives] == [
        ("laps", "max"),
        ("power_per_lap", "min"),
    ]
    assert [p.index for p in front.policies] == list(range(len(shipped_set()[0])))
    assert front.selected is None
    assert front.policies[EXCLUDED].selectable is False
    assert "excluded by the clinician's limits" in (front.policies[EXCLUDED].reason or "")
    # every feasible policy but the excluded one may be chosen
    assert sum(p.selectable for p in front.policies) == int(shipped_set()[0].feasible.sum()) - 1


@pytest.mark.parametrize(
    "parameter",
    [
        '{"laps":0.3,"power_per_lap":0.8}',
        "%7B%22laps%22%3A0.3%2C%22power_per_lap%22%3A0.8%7D",
    ],
    ids=["raw", "percent-encoded"],
)
def test_policies_with_a_target_answers_the_pick_and_changes_nothing(daemon, app, parameter):
    session, statuses = app
    before = statuses.next()
    (reply,) = list(session.get(f"paretochair/{CHAIR}/policies?target={parameter}", timeout=5))
    assert reply.ok is not None
    selected = PoliciesReply.model_validate_json(reply.ok.payload.to_bytes()).selected
    assert selected == pick({"laps": 0.3, "power_per_lap": 0.8})
    after = statuses.next()
    assert (after["target"], after["policy"]) == (before["target"], before["policy"])


def test_policies_refuses_a_target_the_limits_exclude(daemon, app):
    session, _ = app
    (reply,) = list(
        session.get(f"paretochair/{CHAIR}/policies?target={json.dumps(EXCLUDED_TARGET)}", timeout=5)
    )
    assert reply.err is not None
    assert f"policy {EXCLUDED} is excluded" in json.loads(reply.err.payload.to_bytes())["error"]


@pytest.mark.parametrize(
    ("parameter", "reason"),
    [
        ('{"laps":2,"power_per_lap":1}', "target.laps: Input should be less than or equal"),
        ('{"laps":NaN,"power_per_lap":1}', "target.laps"),
        ("laps=1", "target: not JSON"),
        ('{"laps":1}', "missing objective(s)"),
    ],
    ids=["range", "nan", "not-json", "missing-objective"],
)
def test_policies_refuses_a_bad_target_with_a_reason(daemon, app, parameter, reason):
    session, _ = app
    (reply,) = list(session.get(f"paretochair/{CHAIR}/policies?target={parameter}", timeout=5))
    assert reply.err is not None
    error = json.loads(reply.err.payload.to_bytes())
    assert error["contract"] == 1
    assert reason in error["error"]


def test_no_other_session_can_speak_as_the_chair(daemon, app):
    session, _ = app
    with zenoh.open(plain_config(daemon.endpoint)) as impostor:
        nobody_else_speaks_as_the_chair(session, impostor)


# --------------------------------------------------------------------------- requests


def test_a_preference_comes_into_force_and_the_status_confirms_it(daemon, app):
    session, statuses = app
    target = {"laps": 0.8, "power_per_lap": 0.2}
    _put(session, PREF, {"target": target, "request_id": "p1", "set_id": shipped_set()[1]})
    status = statuses.wait_for(lambda s: _request(s, "p1") and s["target"] == target)
    assert status["last_request"] == {
        "kind": "preference",
        "user": "alice",
        "request_id": "p1",
        "accepted": True,
        "reason": None,
    }
    assert status["policy"] == pick(target)


def _pref(laps: float, request_id: str = "bad", **extra: Any) -> bytes:
    body = {"target": {"laps": laps, "power_per_lap": 1}, "request_id": request_id}
    return json.dumps({**body, **extra}).encode()


REFUSED = [
    pytest.param(b"not json at all", "payload: (top level): Invalid JSON", id="not-json"),
    pytest.param(b"\xff\xfe{}", "payload: not UTF-8", id="not-utf8"),
    pytest.param(
        b'{"target": {"laps": NaN, "power_per_lap": 1}, "request_id": "a"}',
        "target.laps",
        id="nan",
    ),
    pytest.param(
        b'{"target": {"laps": Infinity, "power_per_lap": 1}, "request_id": "a"}',
        "target.laps",
        id="infinity",
    ),
    pytest.param(_pref(1.5), "target.laps: Input should be less than or equal to 1", id="range"),
    pytest.param(_pref(-0.1), "target.laps: Input should be greater than or equal to 0", id="neg"),
    pytest.param(
        b'{"target": {"laps": "1", "power_per_lap": 1}, "request_id": "a"}',
        "target.laps: Input should be a valid number",
        id="wrong-type",
    ),
    pytest.param(_pref(1.0, speed=9), "speed: unknown key", id="unknown-field"),
    pytest.param(b'{"target": {"laps": 1}}', "request_id: Field required", id="missing-field"),
    pytest.param(_pref(1.0, pad="x" * MAX_PAYLOAD_BYTES), "over the limit of 4096", id="oversize"),
    pytest.param(
        b'{"target": {"laps": 1, "power_per_lap": 1}, "request_id": "a", "request_id": "b"}',
        "duplicate key 'request_id'",
        id="duplicate-key",
    ),
    pytest.param(
        json.dumps({"target": {"laps": 1}, "request_id": "a"}).encode(),
        "missing objective(s) ['power_per_lap']",
        id="missing-objective",
    ),
    pytest.param(
        json.dumps(
            {"target": {"laps": 1, "power_per_lap": 1, "comfort": 1}, "request_id": "a"}
        ).encode(),
        "unknown objective(s) ['comfort']",
        id="unknown-objective",
    ),
    pytest.param(_pref(1.0, set_id="0" * 64), "is not the loaded set", id="other-set"),
    pytest.param(
        json.dumps({"target": EXCLUDED_TARGET, "request_id": "a"}).encode(),
        f"policy {EXCLUDED} is excluded by the clinician's limits",
        id="excluded-policy",
    ),
]


MODE_REFUSED = [
    pytest.param(b'{"mode": "fast", "request_id": "a"}', "mode: Input should be", id="no-mode"),
    pytest.param(b'{"mode": 1, "request_id": "a"}', "mode: Input should be", id="wrong-type"),
    pytest.param(b"standby", "payload: (top level): Invalid JSON", id="not-json"),
    pytest.param(b'\xff{"mode": "standby"}', "payload: not UTF-8", id="not-utf8"),
    pytest.param(b'{"mode": "standby"}', "request_id: Field required", id="missing-field"),
    pytest.param(
        b'{"mode": "standby", "request_id": "a", "speed": 1}', "speed: unknown key", id="unknown"
    ),
    pytest.param(
        json.dumps({"mode": "standby", "request_id": "a", "pad": "x" * MAX_PAYLOAD_BYTES}).encode(),
        "over the limit of 4096",
        id="oversize",
    ),
]


@pytest.mark.safety("SR-LIMITS-01", "SR-AUTH-02")
@pytest.mark.parametrize(
    ("key", "payload", "reason"),
    [pytest.param(PREF, *p.values, id=f"preference-{p.id}") for p in REFUSED]
    + [pytest.param(MODE, *p.values, id=f"mode-{p.id}") for p in MODE_REFUSED],
)
def test_a_refused_payload_changes_nothing_is_counted_and_named(daemon, app, key, payload, reason):
    session, statuses = app
    before = statuses.next()
    _put(session, key, payload)
    status = statuses.wait_for(lambda s: s["rejected"] == before["rejected"] + 1)
    assert status["last_rejected"]["key"] in (key, key.split("/", 2)[2])
    assert reason in status["last_rejected"]["reason"]
    assert (status["target"], status["policy"], status["mode"]) == (
        before["target"],
        before["policy"],
        before["mode"],
    )


def test_a_key_whose_user_is_not_a_name_is_refused(daemon, app):
    session, statuses = app
    before = statuses.next()
    _put(session, f"paretochair/{CHAIR}/preference/-x", _pref(1.0))
    status = statuses.wait_for(lambda s: s["rejected"] == before["rejected"] + 1)
    assert "the user '-x' is not a valid name" in status["last_rejected"]["reason"]


def test_the_caregiver_client_sets_the_preference_on_the_real_daemon(daemon):
    common = ["--chair", CHAIR, "--connect", daemon.endpoint, "--user", "carer"]
    done = caregiver_cli("set", "laps=0.25", "power_per_lap=0.75", *common)
    assert done.returncode == EXIT_OK, done.stdout + done.stderr
    assert "in force" in done.stdout
    refused = caregiver_cli("set", "laps=0", "power_per_lap=1", *common)
    assert refused.returncode == EXIT_REFUSED, refused.stdout + refused.stderr
    assert f"policy {EXCLUDED} is excluded" in refused.stderr


@pytest.mark.safety("SR-AUTH-02")
def test_a_mode_request_may_lower_authority_and_never_raise_it(daemon, app):
    session, statuses = app
    _put(session, MODE, {"mode": "autonomous", "request_id": "up"})
    status = statuses.wait_for(lambda s: _request(s, "up"))
    assert status["last_request"]["accepted"] is False
    assert "does not lower authority" in status["last_request"]["reason"]
    assert status["mode"] == "manual"
    _put(session, MODE, {"mode": "standby", "request_id": "down"})
    status = statuses.wait_for(lambda s: s["mode"] == "standby")
    assert status["last_request"]["request_id"] == "down"
    assert status["last_request"]["accepted"] is True
    assert status["stop_reason"] == "remote_stop"


# --------------------------------------------------------------------------- the end


def _listening_addresses(pid: int) -> set[str]:
    """The local addresses of the TCP sockets process ``pid`` listens on (from /proc)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        target = os.readlink(fd) if fd.is_symlink() else ""
        if target.startswith("socket:["):
            inodes.add(target[len("socket:[") : -1])
    found = set()
    for table, width in (("tcp", 8), ("tcp6", 32)):
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A" and fields[9] in inodes:  # 0A: LISTEN
                found.add(fields[1].split(":")[0][:width])
    return found


def test_the_daemon_listens_on_loopback_only(daemon):
    # 0100007F: 127.0.0.1 in /proc's little-endian hex
    assert _listening_addresses(daemon.proc.pid) == {"0100007F"}
    (start,) = daemon.events("start")
    assert start.fields["zenoh"] == {
        "mode": "peer",
        "listen": [daemon.endpoint],
        "connect": [],
        "auth": False,
        "acl": False,
        "tls": False,
    }


@pytest.mark.safety("SR-SHUTDOWN-01")
def test_zz_sigterm_exits_0_and_the_audit_log_holds_the_run(daemon):
    alive: queue.Queue[zenoh.SampleKind] = queue.Queue()
    with zenoh.open(plain_config(daemon.endpoint)) as session:
        session.liveliness().declare_subscriber(
            f"paretochair/{CHAIR}/alive", lambda s: alive.put(s.kind), history=True
        )
        assert alive.get(timeout=10) == zenoh.SampleKind.PUT
        assert daemon.stop(signal.SIGTERM) == 0, daemon.text()
        assert alive.get(timeout=10) == zenoh.SampleKind.DELETE  # the token went with it
    events = [r.event for r in daemon.audit()]
    for event in ("start", "zenoh", "ready", "shutdown", "standstill", "exit"):
        assert event in events, event
    assert events.index("shutdown") < events.index("standstill") < events.index("exit")
    (exit_,) = daemon.events("exit")
    assert exit_.fields["reason"] == "SIGTERM"
    assert exit_.fields["standstill"] is True
    link = exit_.fields["zenoh_link"]  # the link's counters, for the flood figures
    assert link["forwarded"] > 0
    assert link["rejected"] > 0
    assert link["published"] > 0
    accepted = daemon.events("preference_request", request_id="p1")
    assert accepted[0].fields["user"] == "alice"
    assert accepted[0].fields["accepted"] is True
    assert accepted[0].fields["origin"] == "zenoh"  # a plain put names no session
    # the caregiver client declares its session (source_info): the audit log names it
    carer = daemon.events("preference_request", user="carer", accepted=True)
    assert str(carer[0].fields["origin"]).startswith("zenoh session ")
    (applied,) = daemon.events("preference_applied", request_id="p1")
    assert applied.fields["accepted"] is True
    refused = [r for r in daemon.events("preference_request") if r.fields["accepted"] is False]
    assert any("excluded by the clinician's limits" in str(r.fields["reason"]) for r in refused)
    bad = daemon.events("rejected_message")
    assert any("Invalid JSON" in str(r.fields["reason"]) for r in bad)
    (up,) = daemon.events("mode_request", request_id="up")
    assert up.fields["accepted"] is False
    (down,) = daemon.events("mode_request", request_id="down")
    assert down.fields["accepted"] is True
    stops = daemon.events("stop")
    assert any(r.fields["stop_reason"] == "remote_stop" for r in stops)
    assert any(r.fields["stop_reason"] == "shutdown" for r in stops)


# --------------------------------------------------------------------------- manual only


@pytest.fixture(scope="module")
def manual(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DaemonProcess]:
    with daemon_process(tmp_path_factory.mktemp("daemon-manual"), args=("--manual-only",)) as proc:
        yield proc


def test_the_manual_only_fallback_publishes_its_status_and_refuses_requests(manual):
    with zenoh.open(plain_config(manual.endpoint)) as session:
        statuses = StatusCollector(session)
        first = statuses.next(timeout=30)
        assert first["set_id"] is None
        assert first["policy"] is None
        assert "no_policy" in first["faults"]
        _put(session, PREF, {"target": {"laps": 1, "power_per_lap": 0}, "request_id": "m"})
        status = statuses.wait_for(lambda s: _request(s, "m"))
        assert status["last_request"]["accepted"] is False
        assert status["last_request"]["reason"] == MANUAL_ONLY
        _put(session, MODE, {"mode": "standby", "request_id": "s"})
        status = statuses.wait_for(lambda s: _request(s, "s"))
        assert status["last_request"]["reason"] == MANUAL_ONLY
        assert status["mode"] == "manual"
        (reply,) = list(session.get(f"paretochair/{CHAIR}/policies", timeout=5))
        assert reply.err is not None
        assert "no Pareto set is loaded" in reply.err.payload.to_string()
    assert manual.stop(signal.SIGINT) == 0
    (start,) = manual.events("start")
    assert start.fields["manual_only"] is True
    assert start.fields["set_id"] is None
