"""SIGHUP against the real daemon process: validate everything, swap only at standstill.

One daemon drives the simulated chair (``--joystick drive-to-goal``) with set A; the
tests, in order, send it a broken set, a config that changes what needs a restart, a
config with a bad value, and then set B while it drives — swapped in only once a remote
``standby`` has brought the chair to a stop. The last test stops it and reads the audit
log.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
import zenoh

from paretochair.daemon.commands.demo import shipped_set_path
from paretochair.policies.setfile import load_set_file, write_set

from .daemon_proc import DaemonProcess, Datagram, daemon_process
from .zenoh_helpers import CHAIR, StatusCollector, plain_config

PREF = f"paretochair/{CHAIR}/preference/alice"
MODE = f"paretochair/{CHAIR}/mode/alice"


@dataclasses.dataclass
class Reloading:
    daemon: DaemonProcess
    session: zenoh.Session
    statuses: StatusCollector
    set_a: str
    set_b: str
    directory: Path

    def rewrite(self, **changes: Any) -> None:
        """Change top-level keys of the daemon's config file."""
        doc = yaml.safe_load(self.daemon.config.read_text())
        doc.update(changes)
        self.daemon.config.write_text(yaml.safe_dump(doc))

    def sighup(self) -> Datagram:
        """Send SIGHUP; the READY=1 that ends the reload (after its RELOADING=1)."""
        notify = self.daemon.notify
        assert notify is not None
        seen = len(notify.messages)
        self.daemon.proc.send_signal(signal.SIGHUP)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            new = notify.messages[seen:]
            reloading = [i for i, m in enumerate(new) if m.fields.get("RELOADING") == "1"]
            if reloading:
                done = [m for m in new[reloading[0] :] if m.fields.get("READY") == "1"]
                if done:
                    return done[0]
            time.sleep(0.05)
        raise TimeoutError("no RELOADING=1 ... READY=1 after SIGHUP")


@pytest.fixture(scope="module")
def reloading(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Reloading]:
    directory = tmp_path_factory.mktemp("daemon-reload")
    sets = directory / "sets"
    sets.mkdir()
    shutil.copy(shipped_set_path(), sets / "a.json")
    shipped = load_set_file(shipped_set_path())
    other = dataclasses.replace(
        shipped.pset,
        provenance=dataclasses.replace(shipped.pset.provenance, created="2026-12-15T00:00:00Z"),
    )
    set_b = write_set(sets / "b.json", other)
    with (
        daemon_process(
            directory,
            args=("--joystick", "drive-to-goal"),
            notify=True,
            pareto_set=str(sets / "a.json"),
            zenoh={"request_rate": 1000.0},
        ) as daemon,
        zenoh.open(plain_config(daemon.endpoint)) as session,
    ):
        statuses = StatusCollector(session)
        statuses.wait_for(lambda s: s["v"] > 0.2, timeout=60)  # the user drives
        yield Reloading(daemon, session, statuses, shipped.sha256, set_b, directory)


def _refused_reload(r: Reloading, reason: str) -> dict[str, Any]:
    before = r.statuses.next()
    done = r.sighup()
    assert "reload refused, nothing changed" in done.fields["STATUS"]
    assert reason in done.fields["STATUS"]
    status = r.statuses.wait_for(lambda s: s["rejected"] > before["rejected"])
    assert status["last_rejected"]["key"] == "reload"
    assert reason in status["last_rejected"]["reason"]
    assert status["set_id"] == r.set_a
    assert status["target"] == before["target"]
    return status


@pytest.mark.safety("SR-RELOAD-01")
def test_a_broken_set_is_refused_and_the_old_one_stays(reloading):
    broken = reloading.directory / "sets" / "broken.json"
    broken.write_text('{"format": "paretochair.pareto-set", "version": 1, "sha256": ')
    reloading.rewrite(pareto_set=str(broken))
    _refused_reload(reloading, str(broken))


@pytest.mark.safety("SR-RELOAD-01")
def test_a_reload_that_changes_what_needs_a_restart_is_refused_naming_it(reloading):
    doc = yaml.safe_load(reloading.daemon.config.read_text())
    reloading.rewrite(
        pareto_set=str(reloading.directory / "sets" / "b.json"),  # good, but not alone
        envelope={"v_max": 0.5},
        bus={**doc["bus"], "channel": "elsewhere"},
    )
    status = _refused_reload(reloading, "changes settings that need a restart")
    assert "bus.channel, envelope.v_max" in status["last_rejected"]["reason"]
    reloading.rewrite(envelope={}, bus=doc["bus"])


@pytest.mark.safety("SR-RELOAD-01")
def test_a_config_with_a_bad_value_is_refused_naming_the_key(reloading):
    reloading.rewrite(envelope={"v_max": "fast"})
    _refused_reload(reloading, "envelope.v_max: Input should be a valid number")
    reloading.rewrite(envelope={})


@pytest.mark.safety("SR-RELOAD-01")
def test_a_good_set_is_swapped_in_only_at_standstill(reloading):
    r = reloading
    r.rewrite(pareto_set=str(r.directory / "sets" / "b.json"))
    r.statuses.wait_for(lambda s: s["v"] > 0.2)  # driving
    r.daemon.proc.send_signal(signal.SIGHUP)
    r.daemon.wait_audit(lambda e: e.event == "reload" and e.fields["stage"] == "validated")
    moving = r.statuses.wait_for(lambda s: s["v"] > 0.2)
    assert moving["set_id"] == r.set_a  # validated, not swapped while the chair moves
    r.session.put(MODE, json.dumps({"mode": "standby", "request_id": "stop"}))
    swapped = r.statuses.wait_for(lambda s: s["set_id"] == r.set_b, timeout=30)
    assert swapped["v"] == 0.0
    assert swapped["mode"] == "standby"
    applied = r.daemon.wait_audit(lambda e: e.event == "reload" and e.fields["stage"] == "applied")
    assert "set_id" in str(applied.fields["changes"])
    assert r.daemon.notify is not None
    assert r.daemon.notify.with_key("READY", "1")[-1].fields["STATUS"].startswith("reload applied")


@pytest.mark.safety("SR-RELOAD-01")
def test_after_the_swap_a_preference_for_the_old_set_is_refused(reloading):
    r = reloading
    target = {"laps": 0.6, "power_per_lap": 0.45}
    r.session.put(PREF, json.dumps({"target": target, "request_id": "old", "set_id": r.set_a}))
    status = r.statuses.wait_for(lambda s: (s["last_request"] or {}).get("request_id") == "old")
    assert status["last_request"]["accepted"] is False
    assert "is not the loaded set" in status["last_request"]["reason"]
    r.session.put(PREF, json.dumps({"target": target, "request_id": "new", "set_id": r.set_b}))
    status = r.statuses.wait_for(lambda s: s["target"] == target)
    assert status["last_request"]["request_id"] == "new"


def test_zz_the_audit_log_holds_every_reload(reloading):
    daemon = reloading.daemon
    assert daemon.stop(signal.SIGTERM) == 0, daemon.text()
    stages = [r.fields["stage"] for r in daemon.events("reload")]
    assert stages == [
        "requested",
        "refused",
        "requested",
        "refused",
        "requested",
        "refused",
        "requested",
        "validated",
        "applied",
    ]
    (exit_,) = daemon.events("exit")
    assert exit_.fields["reloads"] == 1
