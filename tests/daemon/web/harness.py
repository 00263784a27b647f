"""The parts the web app's tests (and ``bench/bench_web.py``) run: a chair process, the
web app process, a headless Chromium.

**The chair process is chosen in one place**, :func:`start_chair`: the real daemon
(``paretochair run --sim shuttle-run --sim-speed 1 --zenoh-listen tcp/127.0.0.1:PORT``).
``PARETOCHAIR_TEST_CHAIR=memport`` swaps in ``tests.daemon.zenoh_chair`` (the real
``RemoteLink`` over the in-memory control port), to tell a web-app fault from a daemon one.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from paretochair.daemon.caregiver import CaregiverClient, CaregiverError
from paretochair.daemon.contract import StatusPayload
from paretochair.daemon.web.passwords import set_password
from paretochair.daemon.zenoh_config import ClientSettings
from paretochair.policies.selector import get_selector

from ..memport import shipped_set
from ..rig import FRUGAL_TARGET
from ..zenoh_helpers import CHAIR, ROOT, chair_command, free_port, loopback

#: The caregiver's web login used by the tests.
LOGIN, PASSWORD = "alice", "correct horse battery"
#: The ``<user>`` of the keys the web app writes.
ZENOH_USER = "webapp"
#: A target whose pick the clinician's limits exclude in every chair the harness starts.
#: The target whose policy the chair's limits exclude.
EXCLUDED_TARGET = FRUGAL_TARGET
CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"


def pick(target: dict[str, float]) -> int:
    """The policy the paper's nearest selector picks for ``target`` on the shipped set."""
    return get_selector("nearest").select(shipped_set()[0], target).index


#: The policy the chairs' limits exclude.
EXCLUDED = pick(EXCLUDED_TARGET)


def chair_kind() -> str:
    """``daemon`` (the default) or ``memport``: which chair process :func:`start_chair` starts."""
    forced = os.environ.get("PARETOCHAIR_TEST_CHAIR", "daemon")
    if forced not in ("daemon", "memport"):
        raise RuntimeError(f"PARETOCHAIR_TEST_CHAIR={forced!r}: use daemon or memport")
    return forced


@dataclass
class ChairHandle:
    """A chair in its own process on a fixed endpoint, that can be killed and restarted.

    ``zenoh`` is the ``zenoh:`` settings (only for the in-memory chair: the daemon's
    come from ``--zenoh-listen``).
    """

    kind: str
    endpoint: str
    workdir: Path
    zenoh: dict[str, Any] = field(default_factory=dict)
    credentials: dict[str, str] = field(default_factory=dict)
    """``user`` and ``password_file`` of the test's own client, when the chair needs them."""
    proc: subprocess.Popen[str] | None = None
    starts: int = 0

    def start(self) -> None:
        """Start the chair process; return once it publishes its status."""
        if self.kind == "daemon":
            config = self._daemon_config()
            cmd = [
                sys.executable,
                "-m",
                "paretochair.daemon",
                "run",
                "--config",
                str(config),
                "--chair-id",
                CHAIR,
                "--sim",
                "shuttle-run",
                "--sim-speed",
                "1",
                "--zenoh-listen",
                self.endpoint,
            ]
        else:
            settings = {"listen": [self.endpoint], "request_rate": 1000.0, **self.zenoh}
            cmd = chair_command(settings, exclude=(EXCLUDED,))
        log = (self.workdir / f"chair-{self.starts}.log").open("w")
        self.proc = subprocess.Popen(
            cmd,
            cwd=ROOT,
            stdin=subprocess.PIPE,
            stdout=log,
            stderr=subprocess.STDOUT,
            text=True,
        )
        log.close()
        self.starts += 1
        self._wait_for_status()

    def kill(self) -> None:
        """SIGKILL the chair (no clean shutdown: as a crash or a pulled cable)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(30)

    def restart(self) -> None:
        """Start it again on the same endpoint."""
        self.kill()
        self.start()

    def stop(self) -> None:
        """Stop it cleanly (``quit`` on stdin / SIGTERM), killing it if it hangs."""
        proc = self.proc
        if proc is None or proc.poll() is not None:
            return
        try:
            if self.kind == "daemon":
                proc.send_signal(signal.SIGTERM)
                proc.wait(30)
            else:
                proc.communicate("quit\n", timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)

    def client(self, **settings: Any) -> CaregiverClient:
        """A caregiver client of this chair (the test's own view of the status)."""
        options = {"connect": [self.endpoint], **self.credentials, **settings}
        return CaregiverClient(ClientSettings(**options), CHAIR, user="observer")

    def status(self) -> StatusPayload:
        """A fresh status, read by the test's own client."""
        with self.client() as c:
            return c.status()

    def _wait_for_status(self, timeout: float = 90.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc is not None and self.proc.poll() is not None:
                raise RuntimeError(f"the chair process exited with {self.proc.returncode}")
            with contextlib.suppress(CaregiverError), self.client(connect_timeout=1.0) as c:
                c.status(timeout=1.0)
                return
            time.sleep(0.2)
        raise RuntimeError(f"the chair at {self.endpoint} sent no status in {timeout:g} s")

    def _daemon_config(self) -> Path:
        from ..rig import (  # noqa: PLC0415 (the daemon's own test rig)
            LIMITS,
            PRESETS_FRUGAL_EXCLUDED,
            write_config,
        )

        pset, set_id = shipped_set()
        limits = {
            **LIMITS,
            "policies": {
                "set_sha256": set_id,
                "allowed": [i for i in range(len(pset)) if i != EXCLUDED],
            },
        }
        return write_config(
            self.workdir / "daemon", limits=limits, modes={"presets": PRESETS_FRUGAL_EXCLUDED}
        )


@contextlib.contextmanager
def start_chair(
    workdir: Path,
    *,
    kind: str | None = None,
    credentials: dict[str, str] | None = None,
    **zenoh: Any,
) -> Iterator[ChairHandle]:
    """A chair process on a free loopback port (see the module docstring for which one).

    Args:
        workdir: Where its config and log go.
        kind: ``daemon`` or ``memport`` (default: :func:`chair_kind`).
        credentials: ``user`` and ``password_file`` of the test's own client.
        zenoh: ``zenoh:`` settings of the in-memory chair (``auth``, ``acl``).
    """
    handle = ChairHandle(
        kind or chair_kind(), loopback(free_port()), workdir, zenoh, credentials or {}
    )
    try:
        handle.start()
        yield handle
    finally:
        handle.stop()
        handle.kill()


# --------------------------------------------------------------------------- the web app


def write_logins(path: Path) -> Path:
    """A logins file with the tests' caregiver."""
    set_password(path, LOGIN, PASSWORD)
    return path


@dataclass
class WebApp:
    """``paretochair caregiver serve`` in its own process."""

    proc: subprocess.Popen[str]
    url: str
    """``http://127.0.0.1:PORT`` (no trailing slash)."""
    output: list[str]
    """Its stdout and stderr lines so far."""

    @property
    def host(self) -> str:
        """``127.0.0.1:PORT``."""
        return self.url.split("://", 1)[1]

    def stop(self) -> int:
        """SIGTERM; its exit code (it must close its Zenoh session and exit)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
                raise
        return self.proc.returncode


@contextlib.contextmanager
def serve(
    logins: Path, endpoint: str, *extra: str, user: str = ZENOH_USER, timeout: float = 60.0
) -> Iterator[WebApp]:
    """Start the web app for chair ``c42`` at ``endpoint``; yield once it listens."""
    cmd = [
        sys.executable,
        "-m",
        "paretochair.daemon",
        "caregiver",
        "serve",
        "--chair",
        CHAIR,
        "--connect",
        endpoint,
        "--user",
        user,
        "--listen",
        "127.0.0.1:0",
        "--logins",
        str(logins),
        *extra,
    ]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1
    )
    output: list[str] = []
    found = threading.Event()
    url: list[str] = []

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            output.append(line.rstrip("\n"))
            match = re.search(r"(https?://[0-9.]+:\d+)/", line)
            if match and not url:
                url.append(match.group(1))
                found.set()
        found.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        if not found.wait(timeout) or not url:
            raise RuntimeError("the web app did not start:\n" + "\n".join(output))
        app = WebApp(proc, url[0], output)
        yield app
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)
        reader.join(5)


# --------------------------------------------------------------------------- the browser


def browser_missing() -> str | None:
    """Why the browser tests cannot run here (None: they can)."""
    missing = [p for p in (CHROMIUM, CHROMEDRIVER) if shutil.which(p) is None]
    if missing:
        return (
            f"{', '.join(missing)} not found: run 'bash .ci/browser' (as root it installs "
            "Debian's chromium and chromium-driver)"
        )
    return None


@contextlib.contextmanager
def chromium(width: int = 1280, height: int = 1000, *, phone: bool = False) -> Iterator[Any]:
    """A headless Chromium under chromedriver with its network (performance) log on.

    ``phone``: emulate a phone's screen of ``width`` x ``height`` CSS pixels (touch, 3x).
    """
    from selenium import webdriver  # noqa: PLC0415
    from selenium.webdriver.chrome.service import Service  # noqa: PLC0415

    problem = browser_missing()
    if problem is not None:
        raise RuntimeError(problem)
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in (
        "--headless=new",
        "--no-sandbox",  # root in CI
        "--disable-dev-shm-usage",
        "--disable-gpu",
        f"--window-size={width},{height}",
        # Chromium's own background traffic off: no network here, and none wanted
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-default-apps",
        "--no-first-run",
        "--disable-features=Translate,OptimizationHints,MediaRouter",
        "--lang=en-GB",
    ):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"performance": "ALL", "browser": "ALL"})
    if phone:
        options.add_experimental_option(
            "mobileEmulation",
            {"deviceMetrics": {"width": width, "height": height, "pixelRatio": 3.0, "touch": True}},
        )
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    try:
        driver.set_page_load_timeout(60)
        yield driver
    finally:
        driver.quit()


def requested_urls(driver: Any) -> list[str]:
    """Every URL the browser asked for since the last call (from its performance log)."""
    urls = []
    for entry in driver.get_log("performance"):
        message = json.loads(entry["message"])["message"]
        if message.get("method") == "Network.requestWillBeSent":
            urls.append(message["params"]["request"]["url"])
        elif message.get("method") == "Network.webSocketCreated":
            urls.append(message["params"]["url"])
    return urls
