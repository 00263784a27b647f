"""The daemon's Zenoh link against plain Zenoh sessions on 127.0.0.1 (no scouting).

The link runs over the in-memory control port (:mod:`tests.daemon.memport`); the other
side is a hand-made zenoh session, as an app written from the README would use.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest
import zenoh

from paretochair.daemon.caregiver import CaregiverClient
from paretochair.daemon.contract import MAX_PAYLOAD_BYTES, PoliciesReply, StatusPayload
from paretochair.daemon.remote import RemoteError, RemoteLink, parse_request, parse_target
from paretochair.daemon.zenoh_config import ClientSettings, ZenohSettings

from .memport import LoopThread, MemoryPort
from .zenoh_helpers import CHAIR, StatusCollector, free_port, loopback, plain_config

PREF = f"paretochair/{CHAIR}/preference/alice"
MODE = f"paretochair/{CHAIR}/mode/alice"
FRUGAL = {"laps": 0.0, "power_per_lap": 1.0}


@dataclass
class Rig:
    port: MemoryPort
    link: RemoteLink
    app: zenoh.Session
    status: StatusCollector

    def put(self, key: str, payload: bytes | str) -> None:
        self.app.put(key, payload.encode() if isinstance(payload, str) else payload)

    def get(self, selector: str) -> list[zenoh.Reply]:
        return list(self.app.get(selector, timeout=5))


@pytest.fixture
def rig() -> Iterator[Rig]:
    port_number = free_port()
    # A high request rate: these tests send a few messages in quick succession on purpose.
    settings = ZenohSettings(listen=[loopback(port_number)], request_rate=1000.0)
    port = MemoryPort(chair_id=CHAIR)
    port.excluded = frozenset({port._pick(FRUGAL)})  # the clinician excludes the most frugal
    with (
        LoopThread(port),
        RemoteLink(settings, CHAIR, port) as link,
        zenoh.open(plain_config(loopback(port_number))) as app,
    ):
        collector = StatusCollector(app)
        collector.next()  # the link is up and publishing to us
        yield Rig(port, link, app, collector)


def _preference(laps: float, contacts: float, power: float, request_id: str) -> str:
    return json.dumps(
        {
            "target": {"laps": laps, "power_per_lap": power},
            "request_id": request_id,
        }
    )


def test_a_valid_preference_comes_into_force_and_is_confirmed(rig):
    rig.put(PREF, _preference(1.0, 1.0, 0.0, "r1"))
    status = rig.status.wait_for(lambda s: s["target"] == {"laps": 1.0, "power_per_lap": 0.0})
    assert status["last_request"] == {
        "kind": "preference",
        "user": "alice",
        "request_id": "r1",
        "accepted": True,
        "reason": None,
    }
    assert status["policy"] == rig.port._pick({"laps": 1.0, "power_per_lap": 0.0})
    StatusPayload.model_validate_json(rig.status.raw[-1])  # the wire form is the contract's
    assert rig.port.audit[-1] == (
        "preference",
        {"user": "alice", "origin": "zenoh", "accepted": True},
    )


def test_the_origin_names_the_session_an_app_declares(rig):
    settings = ClientSettings(connect=[rig.link.settings.listen[0]])
    with CaregiverClient(settings, CHAIR, user="carer") as client:
        client.set_preference({"laps": 0.4, "power_per_lap": 0.6})
        zid = str(client._require_session().zid())
    event, fields = rig.port.audit[-1]
    assert (event, fields["user"], fields["origin"]) == (
        "preference",
        "carer",
        f"zenoh session {zid}",
    )


def test_a_long_open_client_compares_with_a_fresh_status(rig):
    """Statuses wait in a client's buffer; an old refusal on its key must not be taken
    for the refusal of its next request."""
    settings = ClientSettings(connect=[rig.link.settings.listen[0]])
    with CaregiverClient(settings, CHAIR, user="alice") as client:
        client.status()
        time.sleep(0.3)  # statuses from before the refusal pile up in the client's buffer
        rig.put(PREF, b"garbage")  # refused, on alice's key, while the client buffers
        rig.status.wait_for(lambda s: s["rejected"] == 1)
        done = client.set_preference({"laps": 0.45, "power_per_lap": 0.55})
    assert done.status.rejected == 1


REFUSED = [
    pytest.param(b"not json", "Invalid JSON", id="not-json"),
    pytest.param(b"\xff\xfe{}", "not UTF-8", id="not-utf8"),
    pytest.param(
        b'{"target": {"laps": NaN, "power_per_lap": 1}, "request_id": "a"}',
        "target.laps: Input should be a finite number",
        id="nan",
    ),
    pytest.param(
        b'{"target": {"laps": -Infinity, "power_per_lap": 1}, "request_id": "a"}',
        "target.laps: Input should be a finite number",
        id="infinity",
    ),
    pytest.param(
        b'{"target": {"laps": 1.01, "power_per_lap": 1}, "request_id": "a"}',
        "target.laps: Input should be less than or equal to 1",
        id="above-1",
    ),
    pytest.param(
        b'{"target": {"laps": -0.5, "power_per_lap": 1}, "request_id": "a"}',
        "target.laps: Input should be greater than or equal to 0",
        id="below-0",
    ),
    pytest.param(
        b'{"target": {"laps": "1", "power_per_lap": 1}, "request_id": "a"}',
        "target.laps: Input should be a valid number",
        id="string-number",
    ),
    pytest.param(
        b'{"target": {"laps": true, "power_per_lap": 1}, "request_id": "a"}',
        "target.laps: Input should be a valid number",
        id="bool",
    ),
    pytest.param(b'{"target": [1, 1, 1], "request_id": "a"}', "target: Input should be", id="list"),
    pytest.param(
        b'{"target": {"laps": 1, "power_per_lap": 1}}',
        "request_id: Field required",
        id="no-id",
    ),
    pytest.param(
        b'{"target": {"laps": 1, "power_per_lap": 1}, "request_id": 7}',
        "request_id: Input should be a valid string",
        id="id-type",
    ),
    pytest.param(
        b'{"target": {"laps": 1, "power_per_lap": 1}, "request_id": "a", "speed": 9}',
        "speed: unknown key",
        id="extra-key",
    ),
    pytest.param(
        b'{"target": {"laps": 1, "power_per_lap": 1}, "request_id": "a", "set_id": "abc"}',
        "set_id: String should match pattern",
        id="set-id-shape",
    ),
    pytest.param(
        b'{"target": {"laps": 1, "power_per_lap": 1}, "request_id": "a", "pad": "'
        + b"x" * MAX_PAYLOAD_BYTES
        + b'"}',
        "over the limit of 4096",
        id="oversize",
    ),
    pytest.param(
        b'{"target": {"laps": 1, "power_per_lap": 1}, "request_id": "a", "request_id": "b"}',
        "duplicate key 'request_id'",
        id="duplicate-key",
    ),
]


@pytest.mark.parametrize(("payload", "reason"), REFUSED)
def test_a_refused_payload_changes_nothing_is_counted_and_named(rig, payload, reason):
    before = rig.status.next()
    rig.put(PREF, payload)
    status = rig.status.wait_for(lambda s: s["rejected"] == before["rejected"] + 1)
    assert status["last_rejected"]["key"] == PREF
    assert reason in status["last_rejected"]["reason"]
    assert status["target"] == before["target"]
    assert status["policy"] == before["policy"]
    assert status["last_request"] == before["last_request"]
    assert rig.link.stats().forwarded == 0


@pytest.mark.parametrize(
    ("target", "extra", "reason"),
    [
        pytest.param({"laps": 1}, {}, "missing objective(s) power_per_lap", id="missing"),
        pytest.param(
            {"laps": 1, "power_per_lap": 1, "comfort": 1},
            {},
            "unknown objective 'comfort'",
            id="unknown",
        ),
        pytest.param(
            {"laps": 1, "power_per_lap": 1},
            {"set_id": "0" * 64},
            "is not the loaded set",
            id="other-set",
        ),
        pytest.param(
            {"laps": 0.0, "power_per_lap": 1.0},
            {},
            "the clinician's limits exclude",
            id="excluded-policy",
        ),
    ],
)
def test_the_daemon_refuses_what_the_set_does_not_allow(rig, target, extra, reason):
    before = rig.status.next()
    rig.put(PREF, json.dumps({"target": target, "request_id": "q1", **extra}))
    status = rig.status.wait_for(
        lambda s: s["last_request"] is not None and s["last_request"]["request_id"] == "q1"
    )
    assert status["last_request"]["accepted"] is False
    assert reason in status["last_request"]["reason"]
    assert status["target"] == before["target"]
    assert status["policy"] == before["policy"]


def test_the_loaded_set_id_is_accepted(rig):
    body = json.loads(_preference(0.2, 1.0, 0.8, "s1"))
    body["set_id"] = rig.port.set_id
    rig.put(PREF, json.dumps(body))
    status = rig.status.wait_for(lambda s: s["target"] == body["target"])
    assert status["last_request"]["accepted"] is True


def test_mode_requests_may_only_lower_authority(rig):
    rig.put(MODE, json.dumps({"mode": "autonomous", "request_id": "up"}))
    status = rig.status.wait_for(lambda s: (s["last_request"] or {}).get("request_id") == "up")
    assert status["last_request"]["accepted"] is False
    assert "only the chair raises it" in status["last_request"]["reason"]
    assert status["mode"] == "shared"
    rig.put(MODE, json.dumps({"mode": "standby", "request_id": "down"}))
    status = rig.status.wait_for(lambda s: s["mode"] == "standby")
    assert status["last_request"]["request_id"] == "down"
    assert status["last_request"]["kind"] == "mode"
    rig.put(MODE, json.dumps({"mode": "flying", "request_id": "bad"}))
    status = rig.status.wait_for(lambda s: s["rejected"] >= 1)
    assert (
        "mode: Input should be 'standby', 'manual', 'shared' or 'autonomous'"
        in (status["last_rejected"]["reason"])
    )


def test_a_key_whose_user_is_not_a_name_is_refused(rig):
    rig.put(f"paretochair/{CHAIR}/preference/-x", _preference(1, 1, 1, "k"))
    status = rig.status.wait_for(lambda s: s["rejected"] >= 1)
    assert "the user '-x' is not a valid name" in status["last_rejected"]["reason"]


def test_status_is_republished_without_changes_with_consecutive_seq():
    port_number = free_port()
    port = MemoryPort(chair_id=CHAIR)  # no loop: nothing ever changes
    settings = ZenohSettings(listen=[loopback(port_number)], status_period=0.1)
    with (
        RemoteLink(settings, CHAIR, port),
        zenoh.open(plain_config(loopback(port_number))) as app,
    ):
        collector = StatusCollector(app)
        seqs = [collector.next()["seq"] for _ in range(4)]
    assert seqs == list(range(seqs[0], seqs[0] + 4))
    assert port.ticks == 0


def test_policies_queryable_lists_the_front(rig):
    (reply,) = rig.get(f"paretochair/{CHAIR}/policies")
    assert reply.ok is not None
    policies = PoliciesReply.model_validate_json(reply.ok.payload.to_bytes())
    assert policies.set_id == rig.port.set_id
    assert [o.name for o in policies.objectives] == ["laps", "power_per_lap"]
    assert len(policies.policies) == len(rig.port.pset)
    assert policies.selected is None
    (excluded,) = rig.port.excluded
    assert not policies.policies[excluded].selectable
    assert policies.policies[excluded].reason == "excluded by the clinician's limits"
    # every feasible policy but the excluded one may be chosen
    assert sum(p.selectable for p in policies.policies) == int(rig.port.pset.feasible.sum()) - 1


@pytest.mark.parametrize(
    "parameter",
    [
        '{"laps":1,"power_per_lap":0.3}',
        "%7B%22laps%22%3A1%2C%22power_per_lap%22%3A0.3%7D",
    ],
    ids=["raw", "percent-encoded"],
)
def test_policies_with_a_target_answers_the_pick_and_changes_nothing(rig, parameter):
    before = rig.status.next()
    (reply,) = rig.get(f"paretochair/{CHAIR}/policies?target={parameter}")
    assert reply.ok is not None
    picked = PoliciesReply.model_validate_json(reply.ok.payload.to_bytes()).selected
    assert picked == rig.port._pick({"laps": 1, "power_per_lap": 0.3})
    after = rig.status.next()
    assert (after["target"], after["policy"]) == (before["target"], before["policy"])


@pytest.mark.parametrize(
    ("parameter", "reason"),
    [
        (
            '{"laps":2,"power_per_lap":1}',
            "target.laps: Input should be less than or equal to 1",
        ),
        ('{"laps":NaN,"power_per_lap":1}', "target.laps: Input should be a finite number"),
        ("laps=1", "target: not JSON"),
        ('{"laps":1}', "missing objective(s) power_per_lap"),
        ('{"laps":0,"power_per_lap":1}', "the clinician's limits exclude"),
    ],
)
def test_policies_refuses_a_bad_target_with_a_reason(rig, parameter, reason):
    (reply,) = rig.get(f"paretochair/{CHAIR}/policies?target={parameter}")
    assert reply.err is not None
    error = json.loads(reply.err.payload.to_bytes())
    assert error["contract"] == 1
    assert reason in error["error"]


def test_alive_token_is_held_while_open_and_withdrawn_at_close():
    port_number = free_port()
    port = MemoryPort(chair_id=CHAIR)
    alive, gone = threading.Event(), threading.Event()

    def on_token(sample: zenoh.Sample) -> None:
        (gone if sample.kind == zenoh.SampleKind.DELETE else alive).set()

    link = RemoteLink(ZenohSettings(listen=[loopback(port_number)]), CHAIR, port).open()
    try:
        with zenoh.open(plain_config(loopback(port_number))) as app:
            replies = list(app.liveliness().get(f"paretochair/{CHAIR}/alive", timeout=5))
            assert [str(r.ok.key_expr) for r in replies if r.ok] == [f"paretochair/{CHAIR}/alive"]
            app.liveliness().declare_subscriber(
                f"paretochair/{CHAIR}/alive", on_token, history=True
            )
            assert alive.wait(10)
            link.close()
            assert gone.wait(10)
    finally:
        link.close()
    assert link.session is None
    link.close()  # idempotent


def test_a_taken_port_is_a_clear_error_and_leaves_nothing_open():
    port_number = free_port()
    settings = ZenohSettings(listen=[loopback(port_number)])
    with (
        RemoteLink(settings, CHAIR, MemoryPort()),
        pytest.raises(RemoteError, match=f"cannot open the session.*{port_number}"),
    ):
        RemoteLink(settings, CHAIR, MemoryPort()).open()


class _BrokenPort(MemoryPort):
    def request_preference(self, user, payload, origin):
        if payload.request_id == "boom":
            raise RuntimeError("the port broke")
        return super().request_preference(user, payload, origin)


def test_a_port_that_raises_does_not_stop_the_link():
    port_number = free_port()
    port = _BrokenPort(chair_id=CHAIR)
    settings = ZenohSettings(listen=[loopback(port_number)], request_rate=1000.0)
    with (
        LoopThread(port),
        RemoteLink(settings, CHAIR, port) as link,
        zenoh.open(plain_config(loopback(port_number))) as app,
    ):
        collector = StatusCollector(app)
        collector.next()
        app.put(PREF, _preference(0.3, 1, 0.7, "boom"))
        app.put(MODE, json.dumps({"mode": "manual", "request_id": "after"}))
        collector.wait_for(lambda s: s["mode"] == "manual")
        assert link.stats().port_errors == 1


def test_the_validators_on_their_own():
    kind, user, payload = parse_request(
        CHAIR, PREF, b'{"target": {"laps": 0.5, "power_per_lap": 1}, "request_id": "a"}'
    )
    assert (kind, user, payload.request_id) == ("preference", "alice", "a")
    with pytest.raises(ValueError, match="not a request key"):
        parse_request(CHAIR, "paretochair/other/preference/alice", b"{}")
    assert parse_target(None) is None
    assert parse_target('{"laps": 1}') == {"laps": 1.0}
    with pytest.raises(ValueError, match="over the limit"):
        parse_target("{" + " " * MAX_PAYLOAD_BYTES + "}")
