"""User/password and the ACL with two real processes: who may set, who may only read,
who gets in at all — and that nobody but the chair can speak as the chair."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from paretochair.daemon.caregiver import (
    EXIT_LOGIN,
    EXIT_OK,
    EXIT_UNCONFIRMED,
    CaregiverClient,
    ChairOfflineError,
    LoginRefusedError,
    NotConfirmedError,
)
from paretochair.daemon.zenoh_config import ClientSettings

from .memport import shipped_set
from .zenoh_helpers import (
    CHAIR,
    ChairProcess,
    StatusCollector,
    caregiver_cli,
    chair_process,
    free_port,
    loopback,
    nobody_else_speaks_as_the_chair,
    plain_config,
)

ACCOUNTS = {"alice": "alice-pw", "bob": "bob-pw", "carol": "carol-pw"}
FAST = {"laps": 1.0, "power_per_lap": 0.0}


@pytest.fixture(scope="module")
def secrets(tmp_path_factory) -> Path:
    home = tmp_path_factory.mktemp("zenoh-auth")
    (home / "users.txt").write_text("".join(f"{u}:{p}\n" for u, p in ACCOUNTS.items()))
    for user, password in ACCOUNTS.items():
        (home / f"{user}.pw").write_text(password + "\n")
    (home / "wrong.pw").write_text("not-the-password\n")
    return home


def _settings(secrets: Path, endpoint: str) -> dict[str, object]:
    return {
        "listen": [endpoint],
        "auth": {"dictionary_file": str(secrets / "users.txt")},
        "acl": {"users": ["alice"], "viewers": ["bob"]},  # carol: an account, no rights
        "request_rate": 1000.0,
    }


@pytest.fixture(scope="module")
def chair(secrets) -> Iterator[ChairProcess]:
    endpoint = loopback(free_port())
    with chair_process(_settings(secrets, endpoint), endpoint) as proc:
        yield proc


def _client(chair: ChairProcess, secrets: Path, user: str, password: str | None = None, **kw):
    settings = ClientSettings(
        connect=[chair.endpoint],
        user=user,
        password_file=str(secrets / f"{password or user}.pw"),
        **kw,
    )
    return CaregiverClient(settings, CHAIR)


def test_a_named_user_sets_its_preference(chair, secrets):
    with _client(chair, secrets, "alice") as alice:
        done = alice.set_preference(FAST)
        assert done.status.last_request is not None
        assert done.status.last_request.user == "alice"
        assert alice.set_mode("manual").status.mode == "manual"


def test_a_viewer_reads_but_cannot_set(chair, secrets):
    with _client(chair, secrets, "bob") as bob:
        assert bob.status().chair_id == CHAIR
        assert len(bob.policies().policies) == len(shipped_set()[0])
        with pytest.raises(NotConfirmedError, match="may not be allowed to write"):
            bob.set_preference({"laps": 0.1, "power_per_lap": 0.9}, timeout=2.0)
        with pytest.raises(NotConfirmedError):
            bob.set_mode("standby", timeout=2.0)


def test_an_account_without_rights_sees_nothing(chair, secrets):
    with (
        _client(chair, secrets, "carol") as carol,
        pytest.raises(ChairOfflineError, match="may not read this chair"),
    ):
        carol.status(timeout=2.0)


@pytest.mark.parametrize(
    ("user", "password", "mode"),
    [
        ("alice", "wrong", "client"),
        ("mallory", "wrong", "client"),
        ("alice", "wrong", "peer"),  # a refused peer login is silent: only the status tells
    ],
)
def test_a_wrong_password_or_unknown_user_never_gets_in(chair, secrets, user, password, mode):
    client = _client(chair, secrets, user, password, mode=mode, connect_timeout=2.0)
    with pytest.raises(LoginRefusedError, match="wrong user/password"):
        _set_through(client)


def _set_through(client: CaregiverClient) -> None:
    with client:
        client.set_preference(FAST, timeout=2.0)


def test_no_credentials_never_get_in(chair):
    with pytest.raises(zenoh.ZError):
        zenoh.open(plain_config(chair.endpoint))


def test_nobody_but_the_chair_speaks_as_the_chair(chair, secrets):
    """bob puts a fake status, serves fake policies and holds an alive token: alice,
    connected to the same chair, sees none of it (the chair's ACL drops them)."""
    with (
        zenoh.open(plain_config(chair.endpoint, user="alice", password="alice-pw")) as alice,
        zenoh.open(plain_config(chair.endpoint, user="bob", password="bob-pw")) as bob,
    ):
        nobody_else_speaks_as_the_chair(alice, bob)


def test_a_user_cannot_write_another_users_keys(secrets):
    """alice puts on bob's keys: the chair never passes them on (checked in its report)."""
    endpoint = loopback(free_port())
    with (
        chair_process(_settings(secrets, endpoint), endpoint) as proc,
        zenoh.open(plain_config(endpoint, user="alice", password="alice-pw")) as alice,
    ):
        statuses = StatusCollector(alice)
        statuses.next()
        body = {"target": {"laps": 0.3, "power_per_lap": 0.7}, "request_id": "as-bob"}
        alice.put(f"paretochair/{CHAIR}/preference/bob", json.dumps(body))
        alice.put(
            f"paretochair/{CHAIR}/mode/bob", json.dumps({"mode": "standby", "request_id": "m"})
        )
        # Zenoh downsamples preference/* per connection: space the next one out.
        time.sleep(0.1)
        body["request_id"] = "own"
        alice.put(f"paretochair/{CHAIR}/preference/alice", json.dumps(body))
        status = statuses.wait_for(lambda s: (s["last_request"] or {}).get("request_id") == "own")
        assert status["mode"] == "shared"
    users = {fields["user"] for event, fields in proc.report["audit"]}
    assert users == {"alice"}
    assert proc.report["link"]["forwarded"] == 1
    assert proc.report["link"]["rejected"] == 0


def test_cli_exit_codes_with_authentication(chair, secrets):
    base = ["--chair", CHAIR, "--connect", chair.endpoint, "--timeout", "2"]
    alice = caregiver_cli("set", "laps=0.5", "power_per_lap=0.5", *base, "--user", "alice",
                 "--password-file", str(secrets / "alice.pw"))  # fmt: skip
    assert alice.returncode == EXIT_OK, alice.stderr
    bob = caregiver_cli("set", "laps=0.5", "power_per_lap=0.5", *base, "--user", "bob",
               "--password-file", str(secrets / "bob.pw"))  # fmt: skip
    assert bob.returncode == EXIT_UNCONFIRMED
    assert "the ACL drops it silently" in bob.stderr
    wrong = caregiver_cli(
        "status", *base, "--user", "alice", "--password-file", str(secrets / "wrong.pw")
    )
    assert wrong.returncode == EXIT_LOGIN
    assert "wrong user/password" in wrong.stderr
