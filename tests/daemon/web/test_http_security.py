"""The web app's security rules over plain HTTP, against the real server on 127.0.0.1
(its own process) with hand-made requests: Host, Origin, CSRF, cookies, CSP, the login
rate limit, and the contract's validation of every request the page can make."""

from __future__ import annotations

import http.client
import json
import re
import ssl
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlencode

import pytest

from .harness import LOGIN, PASSWORD, ChairHandle, WebApp, serve

FAST = {"laps": 1.0, "power_per_lap": 0.0}


@dataclass
class Reply:
    status: int
    headers: http.client.HTTPMessage
    body: bytes

    def json(self) -> Any:
        return json.loads(self.body)

    @property
    def text(self) -> str:
        return self.body.decode()


@dataclass
class Browser:
    """A hand-driven HTTP client: one cookie, the headers a browser on the page sends."""

    app: WebApp
    cookies: dict[str, str] = field(default_factory=dict)
    context: ssl.SSLContext | None = None

    @property
    def origin(self) -> str:
        return self.app.url

    def request(
        self,
        method: str,
        path: str,
        body: bytes | str | None = None,
        *,
        headers: dict[str, str] | None = None,
        host: str | None = None,
        cookies: bool = True,
    ) -> Reply:
        hostport = self.app.host
        conn: http.client.HTTPConnection
        if self.context is not None:
            conn = http.client.HTTPSConnection(hostport, timeout=30, context=self.context)
        else:
            conn = http.client.HTTPConnection(hostport, timeout=30)
        try:
            conn.putrequest(method, path, skip_host=True, skip_accept_encoding=True)
            sent = {"Host": host if host is not None else hostport, **(headers or {})}
            if cookies and self.cookies:
                sent["Cookie"] = "; ".join(f"{k}={v}" for k, v in self.cookies.items())
            data = body.encode() if isinstance(body, str) else body
            if data is not None:
                sent["Content-Length"] = str(len(data))
            for name, value in sent.items():
                if value:  # "" = leave the header out
                    conn.putheader(name, value)
            conn.endheaders(data)
            response = conn.getresponse()
            reply = Reply(response.status, response.headers, response.read())
        finally:
            conn.close()
        for header in reply.headers.get_all("Set-Cookie") or []:
            name, _, rest = header.partition("=")
            value = rest.split(";", 1)[0]
            if value and "Max-Age=0" not in header and "expires=Thu, 01 Jan 1970" not in header:
                self.cookies[name] = value
            else:
                self.cookies.pop(name, None)
        return reply

    def login_form(self) -> str:
        page = self.request("GET", "/login")
        assert page.status == 200
        match = re.search(r'name="csrf" value="([^"]+)"', page.text)
        assert match is not None
        return match.group(1)

    def log_in(self, password: str = PASSWORD, **headers: str) -> Reply:
        token = self.login_form()
        form = urlencode({"csrf": token, "user": LOGIN, "password": password})
        sent = {
            "Origin": self.origin,
            "Content-Type": "application/x-www-form-urlencoded",
            **headers,
        }
        return self.request("POST", "/login", form, headers=sent)

    def csrf(self) -> str:
        page = self.request("GET", "/")
        assert page.status == 200, page.status
        match = re.search(r'name="csrf-token" content="([^"]+)"', page.text)
        assert match is not None
        return match.group(1)

    def apply(self, body: object, **headers: str) -> Reply:
        token = self.csrf()
        sent = {
            "Origin": self.origin,
            "Content-Type": "application/json",
            "X-CSRF-Token": token,
            **headers,
        }
        data = body if isinstance(body, str) else json.dumps(body)
        return self.request("POST", "/api/apply", data, headers=sent)


def preference(target: dict[str, object] | None = None, **extra: object) -> dict[str, object]:
    return {"target": target or FAST, "request_id": "0123456789abcdef", **extra}


@pytest.fixture
def user(app: WebApp) -> Browser:
    b = Browser(app)
    assert b.log_in().status == 303
    return b


# --------------------------------------------------------------------------- Host


@pytest.mark.parametrize(
    "host",
    ["evil.example", "evil.example:{port}", "127.0.0.1:1", "localhost.evil.example:{port}"],
)
def test_a_host_not_on_the_allow_list_is_refused(app, host):
    port = app.host.rsplit(":", 1)[1]
    reply = Browser(app).request("GET", "/login", host=host.format(port=port))
    assert reply.status == 400
    assert reply.headers["Content-Security-Policy"].startswith("default-src 'self'")
    assert "Set-Cookie" not in reply.headers


def test_a_request_without_host_is_refused(app):
    assert Browser(app).request("GET", "/login", host="").status == 400


def test_the_apps_own_host_names_are_served(app):
    port = app.host.rsplit(":", 1)[1]
    for host in (f"127.0.0.1:{port}", f"localhost:{port}", f"LOCALHOST:{port}"):
        assert Browser(app).request("GET", "/login", host=host).status == 200


def test_a_rebound_name_cannot_reach_the_api_even_with_a_session(user):
    # DNS rebinding: the hostile page's requests carry its own name
    reply = user.request("GET", "/api/state", host="attacker.example:80")
    assert reply.status == 400


# --------------------------------------------------------------------------- Origin


def test_state_changing_requests_need_the_apps_origin(user):
    other = user.apply(preference(), Origin="http://evil.example")
    assert other.status == 403
    assert "Origin" in other.text
    missing = user.apply(preference(), Origin="")
    assert missing.status == 403
    assert "without Origin" in missing.text
    port_changed = user.apply(preference(), Origin="http://127.0.0.1:1")
    assert port_changed.status == 403
    null = user.apply(preference(), Origin="null")
    assert null.status == 403


def test_the_login_and_logout_need_the_apps_origin(app):
    b = Browser(app)
    assert b.log_in(Origin="http://evil.example").status == 403
    assert b.log_in(Origin="").status == 403
    assert b.log_in().status == 303
    form = urlencode({"csrf": b.csrf()})
    sent = {"Origin": "http://evil.example", "Content-Type": "application/x-www-form-urlencoded"}
    assert b.request("POST", "/logout", form, headers=sent).status == 403
    assert b.request("GET", "/api/state").status == 200  # still logged in


def test_the_event_stream_refuses_another_origin_and_cross_site_fetches(user):
    assert (
        user.request("GET", "/api/events", headers={"Origin": "http://evil.example"}).status == 403
    )
    cross = user.request("GET", "/api/events", headers={"Sec-Fetch-Site": "cross-site"})
    assert cross.status == 403
    same_site = user.request("GET", "/api/state", headers={"Sec-Fetch-Site": "same-site"})
    assert same_site.status == 403


def test_the_event_stream_starts_with_a_snapshot(user, chair: ChairHandle):
    conn = http.client.HTTPConnection(user.app.host, timeout=30)
    try:
        cookie = "; ".join(f"{k}={v}" for k, v in user.cookies.items())
        conn.request(
            "GET",
            "/api/events",
            headers={"Cookie": cookie, "Origin": user.origin, "Sec-Fetch-Site": "same-origin"},
        )
        response = conn.getresponse()
        assert response.status == 200
        assert response.headers["Content-Type"] == "text/event-stream"
        assert response.headers["Content-Security-Policy"].startswith("default-src 'self'")
        lines: list[str] = []
        while not any(line.startswith("data: ") for line in lines):
            lines.append(response.fp.readline().decode().rstrip("\n"))
        assert "event: snapshot" in lines
        snapshot = json.loads(next(line for line in lines if line.startswith("data: "))[6:])
        assert set(snapshot) == {"chair_id", "link", "status", "policies", "trace"}
        assert snapshot["chair_id"] == "c42"
    finally:
        conn.close()


# --------------------------------------------------------------------------- CSRF


def test_the_api_needs_the_sessions_csrf_token(user):
    assert user.apply(preference(), **{"X-CSRF-Token": ""}).status == 403
    wrong = user.apply(preference(), **{"X-CSRF-Token": "x" * 43})
    assert wrong.status == 403
    assert wrong.json()["error"] == "csrf"
    other = Browser(user.app)
    assert other.log_in().status == 303
    # another session's token is not this one's
    assert user.apply(preference(), **{"X-CSRF-Token": other.csrf()}).status == 403


def test_the_login_form_needs_its_csrf_token(app):
    b = Browser(app)
    b.login_form()
    form = urlencode({"csrf": "forged", "user": LOGIN, "password": PASSWORD})
    sent = {"Origin": b.origin, "Content-Type": "application/x-www-form-urlencoded"}
    reply = b.request("POST", "/login", form, headers=sent)
    assert reply.status == 403
    assert b.request("GET", "/api/state").status == 401


def test_a_json_body_must_say_so(user):
    reply = user.apply(json.dumps(preference()), **{"Content-Type": "text/plain"})
    assert reply.status == 415


# --------------------------------------------------------------------------- sessions


def test_session_cookies_are_httponly_samesite_strict_and_rotated_at_login(app):
    b = Browser(app)
    first = b.request("GET", "/login")
    cookie = first.headers["Set-Cookie"]
    assert "HttpOnly" in cookie
    assert "SameSite=Strict" in cookie
    assert "Path=/" in cookie
    assert "Secure" not in cookie  # plain HTTP on loopback only
    before = dict(b.cookies)
    reply = b.log_in()
    assert reply.status == 303
    assert reply.headers["Location"] == "/"
    assert "SameSite=Strict" in reply.headers["Set-Cookie"]
    assert b.cookies != before  # a new token at login: no fixation
    stale = Browser(app, cookies=before)
    assert stale.request("GET", "/api/state").status == 401


def test_without_a_session_everything_but_the_login_is_refused(app):
    b = Browser(app)
    page = b.request("GET", "/")
    assert page.status == 303
    assert page.headers["Location"] == "/login"
    for path in ("/api/state", "/api/events", "/api/policies"):
        assert b.request("GET", path).status == 401
    reply = b.request(
        "POST",
        "/api/apply",
        json.dumps(preference()),
        headers={"Origin": b.origin, "Content-Type": "application/json"},
    )
    assert reply.status == 401


def test_logout_ends_the_session(user):
    form = urlencode({"csrf": user.csrf()})
    sent = {"Origin": user.origin, "Content-Type": "application/x-www-form-urlencoded"}
    token = dict(user.cookies)
    reply = user.request("POST", "/logout", form, headers=sent)
    assert reply.status == 303
    assert Browser(user.app, cookies=token).request("GET", "/api/state").status == 401


# --------------------------------------------------------------------------- headers


def test_every_response_carries_the_security_headers(user):
    for method, path in (
        ("GET", "/login"),
        ("GET", "/"),
        ("GET", "/static/app.js"),
        ("GET", "/static/nothing.js"),
        ("GET", "/api/state"),
        ("POST", "/api/apply"),
    ):
        reply = user.request(method, path)
        csp = reply.headers["Content-Security-Policy"]
        assert csp.split(";")[0] == "default-src 'self'", (path, csp)
        assert "frame-ancestors 'none'" in csp
        assert reply.headers["X-Content-Type-Options"] == "nosniff"
        assert reply.headers["X-Frame-Options"] == "DENY"
    assert (
        user.request("GET", "/static/app.js").headers["Content-Type"].startswith("text/javascript")
    )
    assert user.request("GET", "/static/../app.py").status == 404


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("body", "says"),
    [
        (preference({"laps": 1.5, "power_per_lap": 0.0}), "target.laps"),
        (preference(comfort=1), "comfort"),
        ({"target": FAST}, "request_id"),
        (preference({"laps": "1", "power_per_lap": 0.0}), "target.laps"),
        (preference(set_id="not-a-hash"), "set_id"),
        ('{"target": {"laps": NaN, "power_per_lap": 0}, "request_id": "r"}', "laps"),
        (
            '{"target": {"laps": 1, "power_per_lap": 0}, "request_id": "r", "request_id": "s"}',
            "duplicate key",
        ),
        ("[1, 2", "payload"),
        (preference(request_id="x" * 120), "request_id"),
    ],
)
def test_apply_is_validated_by_the_contract_before_anything_is_sent(user, body, says):
    reply = user.apply(body)
    assert reply.status == 422, reply.text
    assert reply.json()["error"] == "invalid"
    assert says in reply.json()["message"]


def test_a_body_over_the_contracts_limit_is_refused(user):
    big = preference(request_id="r" * 100, pad=" " * 5000)
    reply = user.apply(json.dumps(big))
    assert reply.status == 422
    assert "over the limit" in reply.json()["message"]
    huge = user.apply(json.dumps(preference(pad=" " * 40_000)))
    assert huge.status == 413


def test_a_valid_preference_is_applied_and_confirmed(user, chair):
    reply = user.apply(preference())
    assert reply.status == 200, reply.text
    done = reply.json()
    assert done["ok"] is True
    assert done["request_id"] == f"web/{LOGIN}/0123456789abcdef"
    assert done["status"]["target"] == FAST
    assert chair.status().policy == done["policy"]


def test_a_preference_the_chair_refuses_is_a_conflict_with_its_reason(user):
    reply = user.apply(preference({"laps": 1.0}))
    assert reply.status == 409
    assert reply.json()["error"] == "refused"
    assert "missing objective" in reply.json()["message"]
    other_set = user.apply(preference(set_id="f" * 64))
    assert other_set.status == 409
    assert "not the loaded set" in other_set.json()["message"]


def test_the_preview_is_validated_and_answered_by_the_chairs_selector(user):
    def preview(target: str) -> Reply:
        return user.request("GET", "/api/policies?target=" + target)

    ok = preview(json.dumps(FAST).replace(" ", ""))
    assert ok.status == 200, ok.text
    assert isinstance(ok.json()["selected"], int)
    bad = preview('{"laps":2,"power_per_lap":0}')
    assert bad.status == 422
    assert "laps" in bad.json()["message"]
    assert preview("not-json").status == 422
    refused = preview('{"laps":1}')
    assert refused.status == 409
    assert "missing objective" in refused.json()["message"]


# --------------------------------------------------------------------------- rate limit


def test_failed_logins_are_rate_limited(logins, chair):
    with serve(logins, chair.endpoint) as app:  # its own limiter
        b = Browser(app)
        for _ in range(5):
            assert b.log_in(password="wrong").status == 401
        limited = b.log_in()  # even the right password, for now
        assert limited.status == 429
        assert int(limited.headers["Retry-After"]) > 0
        assert "Too many failed logins" in limited.text
        assert b.request("GET", "/api/state").status == 401


# --------------------------------------------------------------------------- HTTPS


def _certificate(directory: Path) -> tuple[Path, Path]:
    key, cert = directory / "web.key", directory / "web.pem"
    subprocess.run(
        [
            "openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2",
            "-subj", "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1,DNS:localhost",
            "-keyout", str(key), "-out", str(cert),
        ],
        check=True,
        capture_output=True,
    )  # fmt: skip
    return cert, key


def test_https_cookies_are_secure_and_host_prefixed(logins, chair, tmp_path):
    cert, key = _certificate(tmp_path)
    with serve(logins, chair.endpoint, "--https-cert", str(cert), "--https-key", str(key)) as app:
        assert app.url.startswith("https://")
        context = ssl.create_default_context(cafile=str(cert))
        b = Browser(app, context=context)
        reply = b.log_in()
        assert reply.status == 303
        cookie = reply.headers["Set-Cookie"]
        port = app.host.rsplit(":", 1)[1]
        assert cookie.startswith(f"__Host-paretochair-{port}=")
        assert "Secure" in cookie
        assert "max-age" in reply.headers["Strict-Transport-Security"]
        assert b.request("GET", "/api/state").status == 200
