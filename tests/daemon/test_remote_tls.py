"""mTLS with user/password and the ACL, two processes, certificates made with openssl.

The chair's certificate names ``localhost`` only: a client that connects by another name
(``127.0.0.1``) is refused, which is how the chair's name is pinned; so is a client that
trusts another CA, and one without a client certificate.
"""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from paretochair.daemon.caregiver import CaregiverClient, LoginRefusedError
from paretochair.daemon.zenoh_config import ClientSettings

from .zenoh_helpers import CHAIR, ChairProcess, chair_process, free_port

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def _ca(home: Path, name: str) -> None:
    _openssl(
        "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
        "-keyout", f"{name}.key", "-out", f"{name}.pem", "-days", "2", "-subj", f"/CN={name}",
        cwd=home,
    )  # fmt: skip


def _leaf(home: Path, name: str, ca: str, san: str) -> None:
    _openssl(
        "req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
        "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN={name}",
        cwd=home,
    )  # fmt: skip
    (home / f"{name}.ext").write_text(f"subjectAltName={san}\n")
    _openssl(
        "x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}.key",
        "-CAcreateserial", "-out", f"{name}.pem", "-days", "2", "-extfile", f"{name}.ext",
        cwd=home,
    )  # fmt: skip


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> Path:
    home = tmp_path_factory.mktemp("pki")
    _ca(home, "ca")
    _ca(home, "other-ca")
    _leaf(home, "chair", "ca", "DNS:localhost")
    _leaf(home, "alice", "ca", "DNS:alice")
    _leaf(home, "stranger", "other-ca", "DNS:stranger")
    (home / "users.txt").write_text("alice:alice-pw\n")
    (home / "alice.pw").write_text("alice-pw\n")
    return home


@pytest.fixture(scope="module")
def chair(pki) -> Iterator[ChairProcess]:
    port = free_port()
    settings = {
        "listen": [f"tls/127.0.0.1:{port}"],
        "tls": {
            "root_ca_certificate": str(pki / "ca.pem"),
            "certificate": str(pki / "chair.pem"),
            "private_key": str(pki / "chair.key"),
            "mtls": True,
        },
        "auth": {"dictionary_file": str(pki / "users.txt")},
        "acl": {"users": ["alice"]},
    }
    with chair_process(settings, f"tls/localhost:{port}") as proc:
        yield proc


def _client(
    pki: Path, endpoint: str, *, ca: str = "ca", cert: str | None = "alice"
) -> CaregiverClient:
    tls: dict[str, object] = {
        "root_ca_certificate": str(pki / f"{ca}.pem"),
        "mtls": cert is not None,
    }
    if cert is not None:
        tls["certificate"] = str(pki / f"{cert}.pem")
        tls["private_key"] = str(pki / f"{cert}.key")
    settings = ClientSettings.model_validate(
        {
            "connect": [endpoint],
            "user": "alice",
            "password_file": str(pki / "alice.pw"),
            "tls": tls,
        }
    )
    return CaregiverClient(settings, CHAIR)


def test_mtls_with_the_pinned_name_sets_the_preference(chair, pki):
    with _client(pki, chair.endpoint) as alice:
        done = alice.set_preference({"laps": 1.0, "power_per_lap": 0.0})
    assert done.status.last_request is not None
    assert done.status.last_request.user == "alice"


@pytest.mark.parametrize(
    ("ca", "cert", "by_address"),
    [
        pytest.param("ca", "alice", True, id="name-not-pinned"),
        pytest.param("other-ca", "alice", False, id="chair-not-trusted"),
        pytest.param("ca", "stranger", False, id="client-cert-from-another-ca"),
        pytest.param("ca", None, False, id="no-client-cert"),
    ],
)
def test_refused_tls_sessions(chair, pki, ca, cert, by_address):
    endpoint = chair.endpoint.replace("localhost", "127.0.0.1") if by_address else chair.endpoint
    with pytest.raises(LoginRefusedError):
        _client(pki, endpoint, ca=ca, cert=cert).open()
