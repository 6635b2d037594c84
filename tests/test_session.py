"""`services.session.zenoh_config`: the project's defaults (shared memory off, no multicast, the
client's reconnect policy) and a config file's precedence; and, over a real loopback router, that
large samples travel without creating a zenoh shared-memory segment in /dev/shm."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest

zenoh = pytest.importorskip("zenoh")

from services.session import RECONNECT_RETRY, TransportError, zenoh_config  # noqa: E402

SHM = "transport/shared_memory/enabled"


@pytest.mark.parametrize("mode", ["client", "router", "peer"])
def test_defaults_turn_shared_memory_and_multicast_off(mode: str) -> None:
    conf = zenoh_config(mode=mode)
    assert json.loads(conf.get_json(SHM)) is False
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    retry = json.loads(conf.get_json("connect/retry")) or {}
    assert (retry.get("period_init_ms") == RECONNECT_RETRY["period_init_ms"]) is (mode == "client")


def test_a_config_file_keeps_its_own_shared_memory_setting(tmp_path: Path) -> None:
    on = tmp_path / "on.json5"
    on.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:7447"] } }')
    assert json.loads(zenoh_config(config_file=on).get_json(SHM)) is True  # zenoh's own default
    off = tmp_path / "off.json5"
    off.write_text('{ mode: "client", transport: { shared_memory: { enabled: false } } }')
    assert json.loads(zenoh_config(config_file=off).get_json(SHM)) is False
    with pytest.raises(TransportError, match="does not exist"):
        zenoh_config(config_file=tmp_path / "missing.json5")


def _segments() -> set[str]:
    return {p.name for p in Path("/dev/shm").glob("*.zenoh")}


@pytest.mark.zenoh
@pytest.mark.skipif(not Path("/dev/shm").is_dir(), reason="no /dev/shm on this machine")
def test_large_samples_create_no_shared_memory_segment(zenoh_router: str) -> None:
    """zenoh 1.10.2 would copy payloads >= 3,072 bytes into a lazily created 16 MB pool per
    publishing session (a new /dev/shm/*.zenoh file); the project's sessions send them over TCP."""
    from services.session import open_session

    before = _segments()
    payload = bytes(range(256)) * 400  # 100 kB, like a batch of frames at --rate max
    got: list[bytes] = []
    cond = threading.Condition()

    def on_sample(sample: zenoh.Sample) -> None:
        with cond:
            got.append(sample.payload.to_bytes())
            cond.notify_all()

    with open_session(zenoh_config(connect=zenoh_router)) as rx, \
            open_session(zenoh_config(connect=zenoh_router)) as tx:
        rx.declare_subscriber("t/big", on_sample)
        pub = tx.declare_publisher("t/big", congestion_control=zenoh.CongestionControl.BLOCK)
        t_end = time.monotonic() + 20
        with cond:
            while not got and time.monotonic() < t_end:  # until the router has matched the subscriber
                pub.put(payload)
                cond.wait(0.1)
            n = len(got)
        for _ in range(20):
            pub.put(payload)
        with cond:
            assert cond.wait_for(lambda: len(got) >= n + 20, 20.0), f"{len(got) - n} of 20 samples arrived"
    assert all(p == payload for p in got)
    assert _segments() - before == set(), "a session created a zenoh shared-memory segment"
