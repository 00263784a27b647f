"""The caregiver web app in a real browser (headless Chromium under chromedriver) against a
chair in its own process (:func:`.harness.start_chair`) and the app in its own.

Set ``PARETOCHAIR_SCREENSHOT=daemon/web/screenshot.png`` to write the README's
screenshot (see the README's "The caregiver web app").
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import zenoh
from selenium.common.exceptions import NoSuchElementException, StaleElementReferenceException
from selenium.webdriver.common.action_chains import ActionChains
from selenium.webdriver.common.by import By
from selenium.webdriver.common.keys import Keys
from selenium.webdriver.support.ui import WebDriverWait

from paretochair.daemon.zenoh_config import ClientSettings, client_config

from ..memport import shipped_set
from ..zenoh_helpers import CHAIR, ROOT, free_port, loopback
from .harness import (
    EXCLUDED,
    EXCLUDED_TARGET,
    LOGIN,
    PASSWORD,
    WebApp,
    chromium,
    pick,
    requested_urls,
    serve,
    start_chair,
)

WAIT = 30.0
FAST = {"laps": 1.0, "power_per_lap": 0.0}


def wait(driver: Any, condition: Any, timeout: float = WAIT, message: str = "") -> Any:
    """Poll ``condition`` (a page being replaced while it is read counts as not yet)."""
    ignored = (NoSuchElementException, StaleElementReferenceException)
    waiter = WebDriverWait(driver, timeout, poll_frequency=0.1, ignored_exceptions=ignored)
    return waiter.until(condition, message)


def text(driver: Any, element_id: str) -> str:
    return str(driver.find_element(By.ID, element_id).text)


def link_state(driver: Any) -> str:
    return str(driver.find_element(By.ID, "link").get_attribute("data-state"))


def log_in(driver: Any, app: WebApp, password: str = PASSWORD) -> None:
    # leave the previous test's page (and its app) first: what it asked for since its
    # own check belongs to that app, not to this one
    driver.delete_all_cookies()
    driver.get("about:blank")
    requested_urls(driver)
    driver.get(app.url + "/")
    wait(driver, lambda d: d.current_url.endswith("/login"), message="not sent to the login")
    driver.find_element(By.ID, "user").send_keys(LOGIN)
    driver.find_element(By.ID, "password").send_keys(password)
    driver.find_element(By.ID, "login-button").click()


def open_page(driver: Any, app: WebApp) -> None:
    """Log in and wait until the page shows the chair online with its front."""
    log_in(driver, app)
    wait(driver, lambda d: d.current_url == app.url + "/", message="the login did not succeed")
    wait(driver, lambda d: link_state(d) == "online", message="the chair never showed online")
    wait(driver, lambda d: len(d.find_elements(By.CSS_SELECTOR, "#front-points circle")) > 0)


def only_own_requests(driver: Any, app: WebApp) -> list[str]:
    """The URLs requested since the last call; fails on any not on the app's origin."""
    urls = requested_urls(driver)
    foreign = [u for u in urls if not u.startswith(app.url + "/")]
    assert not foreign, f"requests to other hosts: {foreign}"
    return urls


def viewport_height(driver: Any) -> int:
    return int(driver.execute_script("return window.innerHeight;"))


def preview_pick(driver: Any) -> int | None:
    marked = driver.find_elements(By.CSS_SELECTOR, '#front-points [aria-selected="true"]')
    return int(marked[0].get_attribute("data-index")) if marked else None


# --------------------------------------------------------------------------- tests


def test_the_page_draws_the_chairs_front_and_live_status(browser, app, chair, tmp_path):
    open_page(browser, app)
    with chair.client() as client:
        policies = client.policies()
    points = browser.find_elements(By.CSS_SELECTOR, "#front-points circle")
    assert len(points) == len(policies.policies) == len(shipped_set()[0])
    greyed = {
        int(p.get_attribute("data-index"))
        for p in points
        if p.get_attribute("aria-disabled") == "true"
    }
    expected = {p.index for p in policies.policies if not p.selectable}
    assert greyed == expected
    assert EXCLUDED in greyed  # the clinician's limits
    # infeasible policies (no normalised values) are greyed out too
    assert {p.index for p in policies.policies if p.normalised is None} <= greyed
    # greyed points are not in the keyboard order; the others name their values
    for p in points:
        if int(p.get_attribute("data-index")) in greyed:
            assert p.get_attribute("tabindex") is None
            assert "cannot be chosen" in p.get_attribute("aria-label")
        else:
            assert "laps" in p.get_attribute("aria-label")
    # the live status: mode, policy, speed, battery, and it keeps coming
    wait(browser, lambda d: text(d, "s-mode") in ("standby", "manual", "shared", "autonomous"))
    assert "m/s" in text(browser, "s-speed")
    assert "%" in text(browser, "s-battery") or "unknown" in text(browser, "s-battery")
    first = text(browser, "s-updated")
    wait(browser, lambda d: text(d, "s-updated") != first, message="the status is not live")
    assert browser.find_element(By.ID, "trace-line").get_attribute("points")
    # the axes are the set's two objectives
    assert browser.find_element(By.ID, "x-axis").get_attribute("value") == "laps"
    assert browser.find_element(By.ID, "y-axis").get_attribute("value") == "power_per_lap"
    timing = browser.execute_script(
        "const n = performance.getEntriesByType('navigation')[0];"
        "const f = performance.getEntriesByName('front-drawn');"
        "return [n.loadEventEnd, f.length ? f[f.length - 1].startTime : null];"
    )
    assert timing[0] > 0
    assert timing[1] is not None
    shot = os.environ.get("PARETOCHAIR_SCREENSHOT")
    target = ROOT / shot if shot else tmp_path / "page.png"
    size = browser.get_window_size()
    height = browser.execute_script("return document.documentElement.scrollHeight;")
    browser.set_window_size(size["width"], height + size["height"] - viewport_height(browser))
    try:
        wait(browser, lambda d: "would pick policy" in text(d, "preview"))
        browser.save_screenshot(str(target))  # the whole page
    finally:
        browser.set_window_size(size["width"], size["height"])
    assert target.stat().st_size > 10_000
    assert only_own_requests(browser, app)


def test_clicking_a_point_highlights_it_and_apply_makes_it_the_chairs_policy(browser, app, chair):
    open_page(browser, app)
    before = chair.status()
    with chair.client() as client:
        choosable = [p.index for p in client.policies().policies if p.selectable]
    wanted = next(i for i in choosable if i != before.policy)
    browser.find_element(By.ID, f"policy-{wanted}").click()
    # highlighted before anything is sent: the chair's own selector (?target=) picks it
    wait(browser, lambda d: preview_pick(d) == wanted, message="the pick was not highlighted")
    assert browser.find_elements(By.ID, "pick-mark")
    assert f"would pick policy {wanted}" in text(browser, "preview")
    assert chair.status().policy == before.policy  # nothing sent yet
    browser.find_element(By.ID, "apply").click()
    wait(browser, lambda d: "Done" in text(d, "result"), message="Apply was not confirmed")
    assert f"policy {wanted} in force" in text(browser, "result")
    status = chair.status()
    assert status.policy == wanted
    last = status.last_request
    assert last is not None
    assert last.accepted
    assert last.user == "webapp"  # the app's key ...
    assert last.request_id.startswith(f"web/{LOGIN}/")  # ... and who set it
    wait(browser, lambda d: text(d, "s-policy").startswith(f"{wanted} "))
    wait(browser, lambda d: d.find_elements(By.ID, "active-mark"))
    latency = browser.execute_script(
        "const m = performance.getEntriesByName('apply-to-confirmed');"
        "return m.length ? m[m.length - 1].duration : null;"
    )
    assert latency is not None
    assert latency > 0
    only_own_requests(browser, app)


def test_dragging_the_target_and_the_keyboard_change_the_pick(browser, app):
    open_page(browser, app)
    front = browser.find_element(By.ID, "front")
    # drag from the low-laps end to the high-laps end of the front
    size = front.size
    actions = ActionChains(browser)
    actions.move_to_element_with_offset(
        front, int(-size["width"] * 0.35), int(-size["height"] * 0.3)
    )
    actions.click_and_hold().move_by_offset(int(size["width"] * 0.3), 0)
    actions.move_by_offset(int(size["width"] * 0.35), int(size["height"] * 0.5)).release()
    actions.perform()
    wait(browser, lambda d: preview_pick(d) is not None)
    dragged = preview_pick(browser)
    laps = float(browser.find_element(By.ID, "slider-laps").get_attribute("value"))
    assert laps > 0.6  # the target followed the drag
    # keyboard: the sliders (End = 1, Home = 0), then a policy with the arrow keys + Enter
    browser.find_element(By.ID, "slider-laps").send_keys(Keys.END)
    browser.find_element(By.ID, "slider-power_per_lap").send_keys(Keys.HOME)
    wait(browser, lambda d: d.find_element(By.ID, "value-laps").text == "1")
    fastest = pick({"laps": 1.0, "power_per_lap": 0.0})
    assert fastest != dragged
    wait(browser, lambda d: preview_pick(d) == fastest)
    focusable = browser.find_element(By.CSS_SELECTOR, '#front-points circle[tabindex="0"]')
    start = int(focusable.get_attribute("data-index"))
    focusable.send_keys(Keys.END)
    last = browser.switch_to.active_element
    assert last.get_attribute("data-index") not in (None, str(start))
    last.send_keys(Keys.ENTER)
    chosen = int(last.get_attribute("data-index"))
    wait(browser, lambda d: preview_pick(d) == chosen)
    only_own_requests(browser, app)


def test_a_refused_preference_is_shown_with_the_chairs_reason(browser, app, chair):
    open_page(browser, app)
    # a greyed point cannot be chosen at all
    browser.find_element(By.ID, f"policy-{EXCLUDED}").click()
    wait(browser, lambda d: "cannot be chosen" in text(d, "preview"))
    # a target whose pick the clinician's limits exclude: warned, then refused by the chair
    for name, value in EXCLUDED_TARGET.items():  # as a drag of the slider sets it
        browser.execute_script(
            "const s = document.getElementById(arguments[0]); s.value = arguments[1];"
            "s.dispatchEvent(new Event('input', {bubbles: true}));",
            f"slider-{name}",
            str(value),
        )
    wait(browser, lambda d: "would refuse" in text(d, "preview"), message="no warning")
    assert "clinician's limits" in text(browser, "preview")
    before = chair.status().policy
    browser.find_element(By.ID, "apply").click()
    wait(browser, lambda d: "Refused by the chair" in text(d, "result"))
    assert "clinician's limits" in text(browser, "result")
    assert chair.status().policy == before
    only_own_requests(browser, app)


def test_a_wrong_password_is_refused(browser, app):
    log_in(browser, app, password="not the password")
    wait(browser, lambda d: "Wrong user name or password" in text(d, "login-error"))
    assert browser.current_url.endswith("/login")
    assert browser.find_element(By.ID, "login-error").get_attribute("role") == "alert"
    browser.get(app.url + "/")
    wait(browser, lambda d: d.current_url.endswith("/login"))
    only_own_requests(browser, app)


def test_the_page_is_readable_on_a_phone(app, tmp_path):
    with chromium(width=390, height=844, phone=True) as phone:
        open_page(phone, app)
        width, scroll = phone.execute_script(
            "return [window.innerWidth, document.documentElement.scrollWidth];"
        )
        assert width == 390
        assert scroll <= width  # nothing to scroll sideways
        assert phone.find_element(By.ID, "front").size["width"] <= width
        assert phone.find_element(By.ID, "apply").size["height"] >= 44  # finger-sized
        font = phone.execute_script(
            "return parseFloat(getComputedStyle(document.getElementById('s-mode')).fontSize);"
        )
        assert font >= 16
        phone.save_screenshot(str(tmp_path / "phone.png"))
        only_own_requests(phone, app)


def test_the_page_recovers_when_the_chair_is_killed_and_restarted(browser, logins, tmp_path):
    with start_chair(tmp_path) as chair, serve(logins, chair.endpoint) as app:
        open_page(browser, app)
        boot = chair.status().boot_id
        chair.kill()
        wait(browser, lambda d: link_state(d) == "unreachable", message="the loss was not shown")
        assert "Zenoh down" in text(browser, "link")
        assert chair.endpoint in text(browser, "link")
        assert not browser.find_element(By.ID, "apply").is_enabled()
        chair.start()
        wait(browser, lambda d: link_state(d) == "online", message="the page did not recover")
        assert chair.status().boot_id != boot
        browser.find_element(By.ID, f"policy-{pick(FAST)}").click()
        wait(browser, lambda d: preview_pick(d) == pick(FAST))
        browser.find_element(By.ID, "apply").click()
        wait(browser, lambda d: "Done" in text(d, "result"))
        assert chair.status().policy == pick(FAST)
        only_own_requests(browser, app)
        assert app.stop() == 0  # the app closes its Zenoh session and exits


def test_zenoh_up_without_the_chair_shows_the_chair_offline(browser, logins):
    endpoint = loopback(free_port())
    config = client_config(ClientSettings(connect=[endpoint]))
    config.insert_json5("mode", '"peer"')
    config.insert_json5("listen/endpoints", f'["{endpoint}"]')
    config.insert_json5("connect/endpoints", "[]")
    with zenoh.open(config), serve(logins, endpoint) as app:  # a Zenoh node, no chair on it
        log_in(browser, app)
        wait(browser, lambda d: d.current_url == app.url + "/")
        wait(browser, lambda d: link_state(d) == "silent", message="not shown as chair offline")
        assert "Chair offline" in text(browser, "link")
        assert f"chair {CHAIR}" in text(browser, "link")
        only_own_requests(browser, app)


def test_a_refused_zenoh_login_is_shown(browser, logins, tmp_path: Path):
    (tmp_path / "users.txt").write_text("webapp:right-password\nobserver:observer-pw\n")
    (tmp_path / "wrong.pw").write_text("wrong-password\n")
    (tmp_path / "observer.pw").write_text("observer-pw\n")
    auth = {"auth": {"dictionary_file": str(tmp_path / "users.txt")}}
    own = {"user": "observer", "password_file": str(tmp_path / "observer.pw")}
    with (
        start_chair(tmp_path, kind="memport", credentials=own, **auth) as chair,
        serve(logins, chair.endpoint, "--password-file", str(tmp_path / "wrong.pw")) as app,
    ):
        log_in(browser, app)
        wait(browser, lambda d: d.current_url == app.url + "/")
        wait(browser, lambda d: link_state(d) == "login_refused")
        assert "Login refused" in text(browser, "link")
        assert "user/password" in text(browser, "link")
        only_own_requests(browser, app)
