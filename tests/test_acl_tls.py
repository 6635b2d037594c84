"""TLS endpoints (docs/deploy.md "TLS"): certificates from `deploy/tls/make-certs.sh` (openssl CLI),
a real router process listening on `tls/127.0.0.1:<port>` with the deployed authentication and
access control, real client sessions. Shows that TLS clients trusting the CA connect and exchange
data, that the ACL still holds over TLS, that a client not trusting the CA is refused at open, and
that with mutual TLS a client without a certificate is refused.
"""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

zenoh = pytest.importorskip("zenoh")

from test_acl import Inbox, _router_config, client_config, start_router, stop_router  # noqa: E402

from services.compose import free_port  # noqa: E402

pytestmark = [
    pytest.mark.zenoh,
    pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI"),
]
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("certs")
    subprocess.run(
        ["sh", str(REPO / "deploy" / "tls" / "make-certs.sh"), str(out), "ugv1", "operator"],
        check=True,
        capture_output=True,
    )
    return out


def _tls_router(tmp: Path, certs: Path, mtls: bool) -> tuple[subprocess.Popen, str]:
    endpoint = f"tls/127.0.0.1:{free_port()}"
    tls = {
        "root_ca_certificate": str(certs / "ca.pem"),
        "listen_certificate": str(certs / "router.pem"),
        "listen_private_key": str(certs / "router.key"),
        "enable_mtls": mtls,
    }
    extra = {f"transport/link/tls/{k}": v for k, v in tls.items()}
    return start_router(_router_config(tmp, endpoint, extra)), endpoint


def _tls_client(
    role: str, endpoint: str, certs: Path, *, ca: bool = True, cert: bool = False
) -> zenoh.Config:
    tls: dict[str, object] = {}
    if ca:
        tls["root_ca_certificate"] = str(certs / "ca.pem")
    if cert:
        tls["enable_mtls"] = True
        tls |= {
            "connect_certificate": str(certs / f"{role}.pem"),
            "connect_private_key": str(certs / f"{role}.key"),
        }
    return client_config(role, endpoint, **{f"transport/link/tls/{k}": v for k, v in tls.items()})


@pytest.fixture(scope="module")
def tls_router(tmp_path_factory: pytest.TempPathFactory, certs: Path) -> Iterator[str]:
    proc, endpoint = _tls_router(tmp_path_factory.mktemp("tls"), certs, mtls=False)
    yield endpoint
    stop_router(proc)


def test_tls_clients_trusting_the_ca_exchange_data_under_the_acl(tls_router: str, certs: Path) -> None:
    inbox = Inbox()
    with (
        zenoh.open(_tls_client("operator", tls_router, certs)) as operator,
        zenoh.open(_tls_client("ugv1", tls_router, certs)) as ugv1,
    ):
        operator.declare_subscriber("hiermap/**", inbox)
        first = ("hiermap/ugv1/belief", "b0")
        # the subscription propagates asynchronously: re-send the first sample until it arrives
        with inbox.cond:
            while not inbox.cond.wait_for(lambda: first in inbox.items, timeout=0.2):
                ugv1.put(*first, congestion_control=zenoh.CongestionControl.BLOCK)
        ugv1.put("hiermap/ugv2/belief", "forbidden", congestion_control=zenoh.CongestionControl.BLOCK)
        ugv1.put("hiermap/ugv1/belief", "b1", congestion_control=zenoh.CongestionControl.BLOCK)
        got = inbox.wait_for(("hiermap/ugv1/belief", "b1"))
        assert ("hiermap/ugv2/belief", "forbidden") not in got


def test_tls_client_not_trusting_the_ca_or_with_a_wrong_password_is_refused(
    tls_router: str, certs: Path
) -> None:
    with pytest.raises(zenoh.ZError):
        zenoh.open(_tls_client("ugv1", tls_router, certs, ca=False)).close()
    conf = _tls_client("ugv1", tls_router, certs)
    conf.insert_json5("transport/auth/usrpwd/password", '"wrong"')
    with pytest.raises(zenoh.ZError):
        zenoh.open(conf).close()


def test_mutual_tls_requires_a_client_certificate_from_the_ca(tmp_path: Path, certs: Path) -> None:
    proc, endpoint = _tls_router(tmp_path, certs, mtls=True)
    try:
        with pytest.raises(zenoh.ZError):
            zenoh.open(_tls_client("ugv1", endpoint, certs, cert=False)).close()
        with zenoh.open(_tls_client("ugv1", endpoint, certs, cert=True)) as session:
            assert str(session.zid())
    finally:
        stop_router(proc)
