"""The caregiver client and ``paretochair caregiver`` against a chair in another process."""

from __future__ import annotations

import json
from collections.abc import Iterator

import pytest

from paretochair.daemon.caregiver import (
    EXIT_OFFLINE,
    EXIT_REFUSED,
    EXIT_USAGE,
    CaregiverClient,
    ChairOfflineError,
    NotConfirmedError,
    RequestInvalidError,
    RequestRefusedError,
    parse_assignments,
)
from paretochair.daemon.cli import main
from paretochair.daemon.zenoh_config import ClientSettings
from paretochair.policies.selector import get_selector

from .memport import shipped_set
from .zenoh_helpers import CHAIR, ChairProcess, caregiver_cli, chair_process, free_port, loopback

FAST = {"laps": 1.0, "power_per_lap": 0.0}
FRUGAL = {"laps": 0.0, "power_per_lap": 1.0}


def _pick(target: dict[str, float]) -> int:
    return get_selector("nearest").select(shipped_set()[0], target).index


@pytest.fixture(scope="module")
def chair() -> Iterator[ChairProcess]:
    endpoint = loopback(free_port())
    settings = {"listen": [endpoint], "request_rate": 1000.0}
    with chair_process(settings, endpoint, exclude=(_pick(FRUGAL),), mode="shared") as proc:
        yield proc


@pytest.fixture
def client(chair) -> Iterator[CaregiverClient]:
    with CaregiverClient(ClientSettings(connect=[chair.endpoint]), CHAIR, user="alice") as c:
        yield c


def test_set_returns_once_the_status_shows_it_in_force(client):
    done = client.set_preference({"laps": 0.7, "power_per_lap": 0.3})
    assert done.status.target == {"laps": 0.7, "power_per_lap": 0.3}
    last = done.status.last_request
    assert last is not None
    assert (last.request_id, last.accepted, last.user) == (done.request_id, True, "alice")
    assert "in force" in done.message


def test_a_refused_preference_reports_the_chairs_reason(client):
    with pytest.raises(RequestRefusedError, match="missing objective"):
        client.set_preference({"laps": 1.0})
    with pytest.raises(RequestRefusedError, match="unknown objective 'comfort'"):
        client.set_preference({**FAST, "comfort": 0.5})
    with pytest.raises(RequestRefusedError, match="clinician's limits exclude"):
        client.set_preference(FRUGAL)
    with pytest.raises(RequestRefusedError, match="is not the loaded set"):
        client.set_preference(FAST, set_id="f" * 64)


def test_an_invalid_target_is_refused_before_sending(client):
    with pytest.raises(RequestInvalidError, match=r"target.laps: Input should be less than"):
        client.set_preference({"laps": 1.5, "power_per_lap": 0.0})
    with pytest.raises(RequestInvalidError, match="laps: 'fast' is not a number"):
        parse_assignments(["laps=fast"])


def test_mode_can_be_lowered_not_raised(chair):
    # its own user, so that the mode change cannot confuse the other tests' statuses
    settings = ClientSettings(connect=[chair.endpoint])
    with CaregiverClient(settings, CHAIR, user="nurse") as client:
        with pytest.raises(RequestRefusedError, match="only the chair raises it"):
            client.set_mode("autonomous")
        assert client.set_mode("shared").status.mode == "shared"


def test_status_watch_policies_and_alive(client):
    status = client.status()
    assert status.chair_id == CHAIR
    assert status.set_id == shipped_set()[1]
    seqs = [s.seq for s, _ in zip(client.watch(), range(3), strict=False)]
    assert seqs == sorted(seqs)
    assert len(set(seqs)) == 3
    reply = client.policies()
    assert len(reply.policies) == len(shipped_set()[0])
    assert client.policies(FAST).selected == _pick(FAST)
    with pytest.raises(RequestRefusedError, match="missing objective"):
        client.policies({"laps": 1.0})
    assert client.alive()


def test_a_session_with_no_such_chair_behind_it_is_offline(chair):
    # The session comes up (the endpoint is a chair's), but chair "nobody" never speaks.
    settings = ClientSettings(connect=[chair.endpoint])
    with (
        CaregiverClient(settings, "nobody") as client,
        pytest.raises(ChairOfflineError, match="although the session is up"),
    ):
        client.set_preference(FAST, timeout=1.0)


def test_not_confirmed_is_an_error_with_its_own_code():
    assert NotConfirmedError("x").exit_code == 6
    assert issubclass(NotConfirmedError, TimeoutError)


def test_nothing_listening_is_offline():
    settings = ClientSettings(connect=[loopback(free_port())])
    with pytest.raises(ChairOfflineError, match="nothing answers"):
        CaregiverClient(settings, CHAIR).open()
    peer = ClientSettings(connect=[loopback(free_port())], mode="peer", connect_timeout=1.0)
    with CaregiverClient(peer, CHAIR) as client, pytest.raises(ChairOfflineError):
        client.status(timeout=1.0)


# --------------------------------------------------------------------------- the CLI


def test_cli_set_status_watch_policies(chair, tmp_path):
    base = ["--chair", CHAIR, "--connect", chair.endpoint, "--user", "cli"]
    done = caregiver_cli("set", "laps=0.6", "power_per_lap=0.4", *base)
    assert done.returncode == 0, done.stderr
    assert "in force" in done.stdout
    status = caregiver_cli("status", *base)
    assert status.returncode == 0, status.stderr
    assert "mode         shared" in status.stdout
    assert "target       laps=0.6, power_per_lap=0.4" in status.stdout
    raw = caregiver_cli("status", "--json", *base)
    assert json.loads(raw.stdout)["chair_id"] == CHAIR
    watch = caregiver_cli("watch", "--count", "3", *base)
    assert watch.returncode == 0, watch.stderr
    assert len(watch.stdout.splitlines()) == 3
    png = tmp_path / "front.png"
    table = caregiver_cli(
        "policies", "--target", "laps=1", "power_per_lap=0", "--plot", str(png), *base
    )
    assert table.returncode == 0, table.stderr
    lines = table.stdout.splitlines()
    assert "laps [laps]" in lines[1]
    assert len(lines) == 2 + len(shipped_set()[0]) + 1
    assert sum("<- would be picked" in line for line in lines) == 1
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_script_answers_every_line_in_one_session(chair):
    base = ["--chair", CHAIR, "--connect", chair.endpoint, "--user", "script", "--timeout", "5"]
    lines = "set laps=0.6 power_per_lap=0.4\nset laps=1\nfly\nmode manual\nstatus\n"
    done = caregiver_cli("script", *base, stdin=lines)
    assert done.returncode == 0, done.stderr
    answers = done.stdout.splitlines()
    assert answers[0] == "ok ready"
    assert answers[1].startswith("ok ")
    assert "in force" in answers[1]
    assert answers[2].startswith(f"error {EXIT_REFUSED} ")
    assert "power_per_lap" in answers[2]
    assert answers[3].startswith(f"error {EXIT_USAGE} 'fly'")
    assert answers[4].startswith("ok ")
    status = json.loads(answers[5].removeprefix("ok "))
    assert (status["mode"], status["target"]) == ("manual", {"laps": 0.6, "power_per_lap": 0.4})
    assert len(answers) == 6


def test_cli_exit_codes(chair, capsys):
    base = ["--chair", CHAIR, "--connect", chair.endpoint, "--timeout", "2"]
    refused = caregiver_cli("set", "laps=1", *base)
    assert refused.returncode == EXIT_REFUSED
    assert "missing objective(s) power_per_lap" in refused.stderr
    assert main(["caregiver", "set", "laps=2", "power_per_lap=0", *base]) == EXIT_USAGE
    assert "Input should be less than or equal to 1" in capsys.readouterr().err
    offline = ["--chair", CHAIR, "--connect", loopback(free_port()), "--timeout", "1"]
    assert main(["caregiver", "status", *offline]) == EXIT_OFFLINE
    assert "offline" in capsys.readouterr().err
    assert main(["caregiver", "status", "--chair", CHAIR, "--connect", "tcp/10.0.0.1:7447"]) == (
        EXIT_USAGE
    )
    assert "unencrypted" in capsys.readouterr().err


def test_cli_help_documents_the_exit_codes(capsys):
    with pytest.raises(SystemExit):
        main(["caregiver", "set", "--help"])
    text = capsys.readouterr().out
    for code in range(7):
        assert f"\n  {code}  " in text
