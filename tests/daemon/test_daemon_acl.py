"""User/password and the ACL against the real daemon process (two processes, real usrpwd).

The daemon's config names a dictionary of accounts and an ACL: ``alice`` may set her own
preference and mode, ``bob`` may only read, ``carol`` has an account and no rights.
"""

from __future__ import annotations

import json
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from paretochair.daemon.caregiver import EXIT_LOGIN, EXIT_OK, EXIT_UNCONFIRMED

from .daemon_proc import DaemonProcess, daemon_process
from .zenoh_helpers import (
    CHAIR,
    StatusCollector,
    caregiver_cli,
    nobody_else_speaks_as_the_chair,
    plain_config,
)

ACCOUNTS = {"alice": "alice-pw", "bob": "bob-pw", "carol": "carol-pw"}


@pytest.fixture(scope="module")
def secured(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[DaemonProcess, Path]]:
    home = tmp_path_factory.mktemp("daemon-acl")
    secrets = home / "secrets"
    secrets.mkdir()
    (secrets / "users.txt").write_text("".join(f"{u}:{p}\n" for u, p in ACCOUNTS.items()))
    for user, password in ACCOUNTS.items():
        (secrets / f"{user}.pw").write_text(password + "\n")
    (secrets / "wrong.pw").write_text("not-the-password\n")
    settings = {
        "auth": {"dictionary_file": str(secrets / "users.txt")},
        "acl": {"users": ["alice"], "viewers": ["bob"]},
    }
    with daemon_process(home / "chair", zenoh=settings) as daemon:
        yield daemon, secrets


def _cli(daemon: DaemonProcess, secrets: Path, user: str, password: str, *args: str):
    return caregiver_cli(
        *args,
        "--chair",
        CHAIR,
        "--connect",
        daemon.endpoint,
        "--user",
        user,
        "--password-file",
        str(secrets / f"{password}.pw"),
        "--timeout",
        "3",
    )


def test_a_named_user_sets_her_preference(secured):
    daemon, secrets = secured
    done = _cli(daemon, secrets, "alice", "alice", "set", "laps=0.8", "power_per_lap=0.2")
    assert done.returncode == EXIT_OK, done.stdout + done.stderr


def test_a_viewer_reads_but_cannot_set(secured):
    daemon, secrets = secured
    status = _cli(daemon, secrets, "bob", "bob", "status")
    assert status.returncode == EXIT_OK, status.stdout + status.stderr
    done = _cli(daemon, secrets, "bob", "bob", "set", "laps=0.1", "power_per_lap=0.9")
    assert done.returncode == EXIT_UNCONFIRMED, done.stdout + done.stderr


@pytest.mark.parametrize(
    ("user", "password"), [("alice", "wrong"), ("mallory", "wrong"), ("carol", "wrong")]
)
def test_a_wrong_password_or_an_unknown_user_never_gets_in(secured, user, password):
    daemon, secrets = secured
    done = _cli(daemon, secrets, user, password, "set", "laps=1", "power_per_lap=0")
    assert done.returncode == EXIT_LOGIN, done.stdout + done.stderr


def test_a_user_cannot_write_another_users_keys(secured):
    daemon, _ = secured
    config = plain_config(daemon.endpoint, user="alice", password=ACCOUNTS["alice"])
    with zenoh.open(config) as session:
        statuses = StatusCollector(session)
        before = statuses.next(timeout=30)
        body = {"target": {"laps": 1.0, "power_per_lap": 0.0}, "request_id": "theft"}
        session.put(f"paretochair/{CHAIR}/preference/bob", json.dumps(body))
        mode = {"mode": "standby", "request_id": "m"}
        session.put(f"paretochair/{CHAIR}/mode/bob", json.dumps(mode))
        time.sleep(1.5)  # what the ACL drops never arrives: nothing to wait for
        statuses.drain()
        after = statuses.next()
    assert after["last_request"] == before["last_request"]
    assert after["rejected"] == before["rejected"]
    assert after["target"] == before["target"]
    assert after["mode"] == before["mode"]


def test_a_viewer_cannot_speak_as_the_chair(secured):
    daemon, _ = secured
    with (
        zenoh.open(plain_config(daemon.endpoint, user="alice", password=ACCOUNTS["alice"])) as a,
        zenoh.open(plain_config(daemon.endpoint, user="bob", password=ACCOUNTS["bob"])) as b,
    ):
        nobody_else_speaks_as_the_chair(a, b)


def test_zz_only_alice_reached_the_chair(secured):
    daemon, _ = secured
    assert daemon.stop(signal.SIGTERM) == 0, daemon.text()
    users = {r.fields["user"] for r in daemon.events("preference_request")}
    assert users == {"alice"}
    assert daemon.events("mode_request") == []
    (start,) = daemon.events("start")
    assert start.fields["zenoh"]["auth"] is True
    assert start.fields["zenoh"]["acl"] is True
