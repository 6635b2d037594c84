"""Authentication and access control of the deployed Zenoh configs, over a real loopback router.

The router is a separate Python process running `deploy/zenoh/router.json5` (rewritten for
loopback by the same rules as `hiermap compose-run`: a free port, the users file at its repo path);
the participants are real client sessions opened with `deploy/zenoh/<role>.json5`. A forbidden
put is followed by an allowed one on the same session (same priority, reliable, so in order), so
"the allowed one arrived and the forbidden one did not" shows the router refused it rather than
that it was merely slow.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

zenoh = pytest.importorskip("zenoh")

from services.compose import free_port  # noqa: E402

pytestmark = pytest.mark.zenoh
REPO = Path(__file__).resolve().parents[1]
ZDIR = REPO / "deploy" / "zenoh"
USERS = dict(line.split(":", 1) for line in (ZDIR / "users.txt").read_text().split())

_ROUTER_CODE = """
import sys, zenoh
with zenoh.open(zenoh.Config.from_file(sys.argv[1])):
    print("READY", flush=True)
    sys.stdin.read()
"""


def _router_config(tmp: Path, listen: str, extra: dict | None = None) -> Path:
    data = json.loads(str(zenoh.Config.from_file(str(ZDIR / "router.json5"))))
    data["listen"]["endpoints"] = [listen]
    data["transport"]["auth"]["usrpwd"]["dictionary_file"] = str(ZDIR / "users.txt")
    for dotted, value in (extra or {}).items():
        node = data
        *parents, last = dotted.split("/")
        for p in parents:
            node = node[p]
        node[last] = value
    path = tmp / "router.json5"
    path.write_text(json.dumps(data))
    return path


def start_router(config: Path) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-c", _ROUTER_CODE, str(config)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    line = proc.stdout.readline()  # blocks until the router is listening (or died)
    if line.strip() != "READY":
        proc.kill()
        raise RuntimeError(f"router did not start: {proc.stderr.read()}")
    return proc


def stop_router(proc: subprocess.Popen) -> None:
    proc.stdin.close()  # the router exits when its stdin closes
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def client_config(role: str, endpoint: str, **overrides: object) -> zenoh.Config:
    conf = zenoh.Config.from_file(str(ZDIR / f"{role}.json5"))
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("connect/timeout_ms", "0")  # fail at once instead of waiting for a router
    for key, value in overrides.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


@pytest.fixture(scope="module")
def router(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = start_router(_router_config(tmp_path_factory.mktemp("acl"), endpoint))
    yield endpoint
    stop_router(proc)


class Inbox:
    """Collects (key, payload) pairs from a subscriber callback; `wait_for` waits with a deadline."""

    def __init__(self) -> None:
        self.items: list[tuple[str, str]] = []
        self.cond = threading.Condition()

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.cond:
            self.items.append((str(sample.key_expr), sample.payload.to_string()))
            self.cond.notify_all()

    def wait_for(self, item: tuple[str, str], timeout_s: float = 5.0) -> list[tuple[str, str]]:
        with self.cond:
            ok = self.cond.wait_for(lambda: item in self.items, timeout=timeout_s)
            assert ok, f"{item} never arrived; got {self.items}"
            return list(self.items)


def _open(role: str, endpoint: str) -> zenoh.Session:
    return zenoh.open(client_config(role, endpoint))


def test_wrong_unknown_or_missing_credentials_are_refused_at_open(router: str) -> None:
    bad = [
        client_config("ugv1", router, **{"transport/auth/usrpwd/password": "not-the-password"}),
        client_config("ugv1", router, **{"transport/auth/usrpwd/user": "intruder"}),
        client_config("ugv1", router, **{"transport/auth/usrpwd/user": "ugv2"}),  # ugv1's password
        client_config("ugv1", router, **{"transport/auth/usrpwd": {"user": None, "password": None}}),
    ]
    for conf in bad:
        with pytest.raises(zenoh.ZError):
            zenoh.open(conf).close()
    with _open("ugv1", router):  # the right password on the same router: accepted
        pass


@pytest.mark.parametrize(
    ("role", "forbidden", "allowed"),
    [
        ("ugv1", "hiermap/ugv2/belief", "hiermap/ugv1/belief"),
        ("ugv1", "hiermap/uav/uav1/image", "hiermap/ugv1/map/config"),
        ("ugv2", "hiermap/ugv1/frame", "hiermap/ugv2/frame"),
        ("uav1", "hiermap/ugv1/frame", "hiermap/uav/uav1/image"),
        ("uav1", "hiermap/uav/uav2/image", "hiermap/uav/uav1/image"),
        ("uav1", "hiermap/ugv1/diag", "hiermap/uav1/diag"),  # a UAV's services keep diag under its name
        ("operator", "hiermap/ugv1/belief", None),
    ],
)
def test_publishers_write_only_under_their_own_prefix(
    router: str, role: str, forbidden: str, allowed: str | None
) -> None:
    inbox = Inbox()
    with _open("operator", router) as watcher, _open("ugv2", router) as peer, _open(role, router) as pub:
        # two readers: the operator and another vehicle (a UGV reads everything shared)
        watcher.declare_subscriber("hiermap/**", inbox)
        peer_inbox = Inbox()
        peer.declare_subscriber("hiermap/**", peer_inbox)
        marker = ("hiermap/ugv2/diag", f"marker-{role}")
        # positive control that both subscriptions are in place: an allowed put from ugv2
        with peer.declare_publisher(marker[0], congestion_control=zenoh.CongestionControl.BLOCK) as p:
            deadline = time.monotonic() + 5
            while marker not in inbox.items and time.monotonic() < deadline:
                p.put(marker[1])
                with inbox.cond:
                    inbox.cond.wait_for(lambda: marker in inbox.items, timeout=0.2)
        inbox.wait_for(marker)
        pub.put(forbidden, "forbidden", congestion_control=zenoh.CongestionControl.BLOCK)
        if allowed is not None:
            # same session, same priority, reliable: routed in order after the forbidden put
            pub.put(allowed, "allowed", congestion_control=zenoh.CongestionControl.BLOCK)
            got = inbox.wait_for((allowed, "allowed"))
            peer_got = peer_inbox.wait_for((allowed, "allowed"))
        else:
            # the operator may publish nowhere; its ordered control is a query (allowed) answered by
            # the subscriber's own session: the reply proves the router handled the earlier put and
            # forwarded everything before the query on the peer's link
            peer.declare_queryable("hiermap/ugv2/query/ping", lambda q: q.reply(q.key_expr, "pong"))
            deadline = time.monotonic() + 5
            while _replies(pub, "hiermap/ugv2/query/ping") != ["pong"] and time.monotonic() < deadline:
                pass
            pub.put(forbidden, "forbidden-again", congestion_control=zenoh.CongestionControl.BLOCK)
            assert _replies(pub, "hiermap/ugv2/query/ping") == ["pong"]
            got, peer_got = list(inbox.items), list(peer_inbox.items)
            assert (forbidden, "forbidden-again") not in peer_got
        assert (forbidden, "forbidden") not in got
        assert (forbidden, "forbidden") not in peer_got


def _replies(session: zenoh.Session, key: str) -> list[str]:
    replies = session.get(key, consolidation=zenoh.ConsolidationMode.NONE, timeout=5.0)
    return sorted(r.ok.payload.to_string() for r in replies if r.ok is not None)


def test_queries_reach_only_the_owners_queryable(router: str) -> None:
    key = "hiermap/ugv2/query/node"
    # queriers are separate sessions: a session's own queryable answers it locally, without the router
    with (
        _open("ugv2", router) as owner,
        _open("ugv1", router) as impostor,
        _open("operator", router) as operator_answering,
        _open("operator", router) as operator,
        _open("ugv1", router) as ugv1,
        _open("uav1", router) as uav,
    ):
        impostor.declare_queryable(key, lambda q: q.reply(key, "from-ugv1"))
        operator_answering.declare_queryable(key, lambda q: q.reply(key, "from-operator"))
        owner.declare_queryable(key, lambda q: q.reply(key, "from-ugv2"))
        # the owner's queryable is declared last: once it answers, the router knows all three
        deadline = time.monotonic() + 5
        got = _replies(operator, key)
        while "from-ugv2" not in got and time.monotonic() < deadline:
            got = _replies(operator, key)
        assert got == ["from-ugv2"], got  # operator may query; only ugv2 may answer for ugv2
        assert _replies(ugv1, key) == ["from-ugv2"]  # a UGV may query another vehicle
        assert _replies(uav, key) == ["from-ugv2"]


def test_wildcard_queries_are_answered_by_the_owners_only(router: str) -> None:
    """lcai asks `hiermap/uav/*/image` for every UAV's cached image: the UAV answers, a UGV posing
    as a UAV (a queryable on the same wildcard) is not even declared."""
    images = "hiermap/uav/*/image"
    with _open("uav1", router) as uav, _open("ugv2", router) as impostor, _open("ugv1", router) as lcai:
        impostor.declare_queryable(images, lambda q: q.reply("hiermap/uav/uav9/image", "fake"))
        uav.declare_queryable("hiermap/uav/uav1/image", lambda q: q.reply("hiermap/uav/uav1/image", "real"))
        deadline = time.monotonic() + 5
        got = _replies(lcai, images)
        while "real" not in got and time.monotonic() < deadline:
            got = _replies(lcai, images)
        assert got == ["real"], got


def test_liveliness_tokens_only_under_own_prefix(router: str) -> None:
    with _open("operator", router) as operator, _open("ugv1", router) as ugv1, _open("uav1", router) as uav1:
        tokens = [
            ugv1.liveliness().declare_token("hiermap/ugv2/alive/bayes"),  # forbidden
            uav1.liveliness().declare_token("hiermap/ugv1/alive/uav"),  # forbidden
            ugv1.liveliness().declare_token("hiermap/ugv1/alive/bayes"),  # allowed
            uav1.liveliness().declare_token("hiermap/uav1/alive/uav"),  # allowed: what the uav service holds
        ]
        expected = {"hiermap/ugv1/alive/bayes", "hiermap/uav1/alive/uav"}
        deadline = time.monotonic() + 5
        seen: set[str] = set()
        while not expected <= seen and time.monotonic() < deadline:
            seen = {str(r.ok.key_expr) for r in operator.liveliness().get("hiermap/**") if r.ok is not None}
        assert seen == expected, seen
        # a liveliness subscriber (as an observer would declare) sees the same, via its history
        inbox = Inbox()
        with _open("ugv2", router) as ugv2:
            ugv2.liveliness().declare_subscriber("hiermap/**", inbox, history=True)
            got = inbox.wait_for(("hiermap/uav1/alive/uav", ""))
            inbox.wait_for(("hiermap/ugv1/alive/bayes", ""))
            # a token declared after the subscriber, by its owner: arrives; history already complete
            late = ugv1.liveliness().declare_token("hiermap/ugv1/alive/lcai")
            got = inbox.wait_for(("hiermap/ugv1/alive/lcai", ""))
            assert {k for k, _ in got} == expected | {"hiermap/ugv1/alive/lcai"}, got
            late.undeclare()
        for t in tokens:
            t.undeclare()


def test_healthcheck_command_sees_tokens_with_the_containers_credentials(router: str, tmp_path: Path) -> None:
    """`hiermap healthcheck` (the compose healthcheck) through the authenticated router: 0 when the
    service's liveliness token is there, 1 when it is not."""
    conf = json.loads(str(client_config("ugv1", router)))
    path = tmp_path / "ugv1.json5"
    path.write_text(json.dumps(conf))
    env = {**os.environ, "ZENOH_CONFIG": str(path)}

    def check(service: str) -> subprocess.CompletedProcess:
        argv = [
            sys.executable,
            "-m",
            "services.cli",
            "healthcheck",
            "--vehicle",
            "ugv1",
            "--service",
            service,
        ]
        return subprocess.run(argv, env=env, capture_output=True, text=True, timeout=60)

    with _open("ugv1", router) as ugv1, ugv1.liveliness().declare_token("hiermap/ugv1/alive/bayes"):
        alive, absent = check("bayes"), check("lcai")
    assert alive.returncode == 0 and "hiermap/ugv1/alive/bayes: alive" in alive.stdout, alive.stderr
    assert absent.returncode == 1 and "not alive" in absent.stdout
