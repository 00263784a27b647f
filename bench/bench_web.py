"""The caregiver web app in a real browser: page load, preview and Apply latency.

A chair process (the real daemon when ``paretochair run`` serves Zenoh, else the
in-memory chair: ``tests/daemon/web/harness.py``), ``paretochair caregiver serve`` in its
own process and headless Chromium, all on 127.0.0.1. Measured in the browser (User
Timing marks of ``daemon/web/static/app.js`` and Navigation Timing):

* page load: navigation start -> ``load`` event, and -> the front drawn from the first
  event-stream snapshot (the chair's ``policies`` reply);
* click -> preview: a click on a policy -> the chair's pick for it highlighted
  (``?target=`` answered by the chair);
* Apply -> confirmed: the click on Apply -> the answer that the chair's status confirms
  the preference in force; and -> the page's live status showing the new policy (with
  the daemon, applies are 2.5 s apart: its policy dwell would otherwise be measured).

``--smoke`` (CI): 2 page loads and 4 applies; otherwise 10 and 30.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # run as a script from bench/
    sys.path.insert(0, str(ROOT))

from bench.common import print_table  # noqa: E402
from tests.daemon.web.harness import (  # noqa: E402
    LOGIN,
    PASSWORD,
    chromium,
    serve,
    start_chair,
    write_logins,
)

#: The start time of the newest User Timing mark of a name (null: none yet).
LAST_MARK = (
    "const e = performance.getEntriesByName(arguments[0]);"
    "return e.length ? e[e.length - 1].startTime : null;"
)


def _wait(driver, script, *args, timeout=30.0):
    from selenium.webdriver.support.ui import WebDriverWait  # noqa: PLC0415

    return WebDriverWait(driver, timeout, poll_frequency=0.02).until(
        lambda d: d.execute_script(script, *args)
    )


def _log_in(driver, url):
    from selenium.webdriver.common.by import By  # noqa: PLC0415

    driver.delete_all_cookies()
    driver.get(url + "/login")
    driver.find_element(By.ID, "user").send_keys(LOGIN)
    driver.find_element(By.ID, "password").send_keys(PASSWORD)
    driver.find_element(By.ID, "login-button").click()
    _wait(driver, "return location.pathname === '/' && document.readyState === 'complete';")


def _row(name, ms):
    a = np.asarray(ms)
    return (name, len(a), f"{np.median(a):.1f}", f"{np.percentile(a, 90):.1f}", f"{a.max():.1f}")


def main(smoke: bool = False) -> None:
    from selenium.webdriver.common.by import By  # noqa: PLC0415

    loads, applies = (2, 4) if smoke else (10, 30)
    with tempfile.TemporaryDirectory() as tmp:
        work = pathlib.Path(tmp)
        logins = write_logins(work / "logins.yaml")
        with start_chair(work) as chair, serve(logins, chair.endpoint) as app, chromium() as d:
            _log_in(d, app.url)
            load, front = [], []
            for _ in range(loads):
                d.get(app.url + "/")
                drawn = _wait(d, LAST_MARK, "front-drawn")
                _wait(d, "return performance.getEntriesByType('navigation')[0].loadEventEnd > 0;")
                load.append(
                    d.execute_script(
                        "return performance.getEntriesByType('navigation')[0].loadEventEnd;"
                    )
                )
                front.append(drawn)
            _wait(d, "return document.getElementById('link').dataset.state === 'online';")
            # The daemon holds a policy for policy_dwell (2 s) after a switch: wait it out,
            # so that the numbers are the link's, not the dwell's.
            pause = 2.5 if chair.kind == "daemon" else 0.0
            preview, confirmed, live = [], [], []
            for i in range(applies):
                time.sleep(pause)
                index = (1, 2)[i % 2]  # two policies of the shipped set the harness allows
                d.find_element(By.ID, f"policy-{index}").click()
                _wait(
                    d,
                    "return document.querySelector('#front-points [aria-selected=\"true\"]')"
                    "?.dataset.index === arguments[0];",
                    str(index),
                )
                shown = _wait(d, LAST_MARK, "preview-shown")
                preview.append(shown - d.execute_script(LAST_MARK, "target-set"))
                d.find_element(By.ID, "apply").click()
                _wait(d, "return document.getElementById('result').textContent.startsWith('Done');")
                confirmed.append(
                    d.execute_script(
                        "const m = performance.getEntriesByName('apply-to-confirmed');"
                        "return m[m.length - 1].duration;"
                    )
                )
                _wait(
                    d,
                    "return document.getElementById('s-policy').textContent"
                    ".startsWith(arguments[0]);",
                    f"{index} ",
                )
                click = d.execute_script(LAST_MARK, "apply-click")
                seen = d.execute_script(LAST_MARK, "status-policy")
                live.append(seen - click)
        kind = chair.kind
    print_table(
        f"caregiver web app in headless Chromium, chair process: {kind} "
        "(ms; in the browser's own clock)",
        ["measure", "n", "median", "p90", "max"],
        [
            _row("page load (navigation -> load event)", load),
            _row("page load (navigation -> front drawn)", front),
            _row("click a policy -> chair's pick highlighted", preview),
            _row("Apply -> chair's status confirms it", confirmed),
            _row("Apply -> live status shows the policy", live),
        ],
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--smoke", action="store_true")
    main(smoke=ap.parse_args().smoke)
