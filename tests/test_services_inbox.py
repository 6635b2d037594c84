"""`services.inbox.Inbox` over a real loopback router: per-key order, custom handlers on the caller's
thread, a blocked wait woken by the session-local poke (tick, stop), a forged poke handed on as an
input, and back-pressure of a full channel that never dead-locks the loop."""

from __future__ import annotations

import struct
import threading
import time

import pytest

zenoh = pytest.importorskip("zenoh")

from services.inbox import POKE, Inbox  # noqa: E402
from services.session import open_session, zenoh_config  # noqa: E402


def _drain_until(inbox: Inbox, count: int, deadline_s: float = 20.0) -> list:
    got: list = []
    t_end = time.monotonic() + deadline_s
    while len(got) < count and time.monotonic() < t_end:
        items, _n = inbox.drain()
        got += items
        if len(got) < count:
            item = inbox.wait(None)
            if item is not None:
                got.append(item)
    return got


def test_inbox_keeps_per_key_order_and_runs_handlers_on_the_loop(zenoh_router: str) -> None:
    conf = zenoh_config(connect=zenoh_router)
    stop = threading.Event()
    with open_session(conf) as rx, open_session(zenoh_config(connect=zenoh_router)) as tx:
        inbox = Inbox(rx, capacity=64, stop=stop, tick_s=0.05)
        inbox.subscribe("a", "t/a")
        inbox.subscribe("b", "t/b")
        handled: list[tuple[bytes, str]] = []
        inbox.subscribe("custom:t/c", "t/c", lambda _key, payload, _enc, _prev: handled.append(
            (payload, threading.current_thread().name)))
        # the router has matched the three subscriptions once a probe on each came through
        for key in ("t/a", "t/b", "t/c"):
            t_end = time.monotonic() + 20
            while time.monotonic() < t_end:
                tx.put(key, b"probe", encoding="x", attachment=b"-1")
                if inbox.drain()[1]:
                    break
                inbox.wait(None)  # the first channel, or the tick
        while inbox.drain()[1]:  # the probes
            pass
        handled.clear()
        for i in range(40):
            tx.put("t/a", f"a{i}".encode(), encoding="x", attachment=str(i - 1).encode())
            tx.put("t/b", f"b{i}".encode(), encoding="y", attachment=b"nan")
        tx.put("t/c", b"c0", encoding="z")
        got = _drain_until(inbox, 80)
        a = [p for s, p, *_ in got if s == "a" and p != b"probe"]
        b = [p for s, p, *_ in got if s == "b" and p != b"probe"]
        assert a == [f"a{i}".encode() for i in range(40)] and b == [f"b{i}".encode() for i in range(40)]
        prevs = [prev for s, p, _e, prev, _t in got if s == "a" and p != b"probe"]
        assert prevs == list(range(-1, 39))  # the attachment is the chain link; a bad one is None
        assert all(prev is None for s, p, _e, prev, _t in got if s == "b" and p != b"probe")
        t_end = time.monotonic() + 20
        while not any(p == b"c0" for p, _ in handled) and time.monotonic() < t_end:
            inbox.wait("a")
            inbox.drain()
        assert (b"c0", threading.current_thread().name) in handled
        inbox.close()


def test_a_blocked_wait_ends_by_the_poke_and_a_forged_poke_is_an_input(zenoh_router: str) -> None:
    stop = threading.Event()
    with open_session(zenoh_config(connect=zenoh_router)) as rx, \
            open_session(zenoh_config(connect=zenoh_router)) as tx:
        inbox = Inbox(rx, capacity=8, stop=stop, tick_s=0.05)
        inbox.subscribe("a", "t/p")
        t0 = time.monotonic()
        assert inbox.wait("a") is None  # nothing came: the waker's tick ended the wait
        assert time.monotonic() - t0 < 10 and inbox.pokes_sent >= 1
        # a sample from the network that looks like a poke, beyond the pokes sent: handed on
        t_end = time.monotonic() + 20
        forged = []
        while not forged and time.monotonic() < t_end:
            tx.put("t/p", b"", encoding=POKE)
            items, _n = inbox.drain()
            forged = [it for it in items if it[2] == POKE]
            if not forged:
                it = inbox.wait("a")
                forged = [it] if it is not None else []
        assert forged and forged[0][1] == b""
        assert inbox.pokes_seen <= inbox.pokes_sent
        # stop: a waiting loop returns within a tick
        done = threading.Event()

        def wait_then_flag() -> None:
            inbox.wait("a")
            done.set()

        waiter = threading.Thread(target=wait_then_flag)
        waiter.start()
        stop.set()
        inbox.wake()
        assert done.wait(10)
        waiter.join(10)
        inbox.close()


def test_a_full_channel_back_pressures_the_sender_without_dead_locking(zenoh_router: str) -> None:
    """Capacity 4 and 400 samples on the channel the loop does not wait on: the publisher blocks
    (BLOCK congestion control) until the loop drains; every sample arrives, in order."""
    stop = threading.Event()
    with open_session(zenoh_config(connect=zenoh_router)) as rx, \
            open_session(zenoh_config(connect=zenoh_router)) as tx:
        inbox = Inbox(rx, capacity=4, stop=stop, tick_s=0.05)
        inbox.subscribe("wanted", "t/w")
        inbox.subscribe("flood", "t/f")
        pub = tx.declare_publisher("t/f", congestion_control=zenoh.CongestionControl.BLOCK,
                                   reliability=zenoh.Reliability.RELIABLE)
        t_end = time.monotonic() + 20
        while not inbox.drain()[1] and time.monotonic() < t_end:  # matched once a probe arrives
            pub.put(b"probe", encoding="x")
            inbox.wait("flood")
        sent = threading.Event()

        def flood() -> None:
            for i in range(400):
                pub.put(str(i).encode(), encoding="x")
            sent.set()

        sender = threading.Thread(target=flood)
        sender.start()
        got: list[bytes] = []
        t_end = time.monotonic() + 60
        while len(got) < 400 and time.monotonic() < t_end:
            items, _n = inbox.drain()
            got += [p for _s, p, *_ in items if p != b"probe"]
            if len(got) < 400:
                inbox.wait("wanted")  # blocks on the other channel: only the tick wakes it
        sender.join(30)
        assert sent.is_set() and got == [str(i).encode() for i in range(400)]
        inbox.close()


def test_batches_arrive_unpacked_in_order_and_a_bad_envelope_is_rejected_whole(zenoh_router: str) -> None:
    """The producer side (`Output.stage` + `flush`) over the router: staged messages travel as one
    batch sample (a single one as a plain sample), the inbox hands on every item in order with its
    own chain link and encoding, a custom handler gets them one by one, a bad envelope is reported
    to `on_bad_batch` and none of it is handed on, and history queries still answer per seq."""
    from schemas import batch
    from services.journal import Output

    enc = "application/octet-stream;hiermap.Label/1"
    stop = threading.Event()
    bad: list[tuple[str, str]] = []
    with open_session(zenoh_config(connect=zenoh_router)) as rx, \
            open_session(zenoh_config(connect=zenoh_router)) as tx:
        inbox = Inbox(rx, capacity=64, stop=stop, tick_s=0.05,
                      on_bad_batch=lambda s, e: bad.append((s, str(e))))
        inbox.subscribe("a", "t/ba")
        handled: list[tuple[str, bytes, str, int | None]] = []
        inbox.subscribe("custom:t/bc", "t/bc", lambda *args: handled.append(args))
        for key in ("t/ba", "t/bc"):  # matched once a probe came through
            t_end = time.monotonic() + 20
            while time.monotonic() < t_end:
                tx.put(key, b"probe", encoding="x")
                if inbox.drain()[1]:
                    break
                inbox.wait(None)
        while inbox.drain()[1]:
            pass
        handled.clear()
        out, custom = Output(tx, "t/ba", 1000), Output(tx, "t/bc", 1000)
        msg = [f"message-{i:03d}".encode() for i in range(80)]
        for i in range(70):  # 64 (the cap) + 6: two batch samples
            out.stage(i, msg[i], enc)
        out.flush()
        out.put(70, msg[70], enc)  # alone: a plain sample
        tx.put("t/ba", b"HMB1" + struct.pack("<I", 99), encoding=batch.batch_encoding(enc))  # bad count
        for i in (71, 73, 74):  # a gap in the seqs: the links say so
            out.stage(i, msg[i], enc)
        out.flush()
        for i in range(5):
            custom.stage(i, msg[i], enc)
        custom.flush()
        assert out.batches == 3 and out.published == 74 and custom.batches == 1
        got = [it for it in _drain_until(inbox, 74) if it[1] != b"probe"]
        assert [p for _s, p, *_ in got] == [msg[i] for i in (*range(71), 71, 73, 74)]
        assert [prev for *_x, prev, _t in got] == [-1, *range(70), 70, 71, 73]
        assert {e for _s, _p, e, *_ in got} == {enc}
        assert bad and bad[0][0] == "a" and "Batch.count: 99" in bad[0][1] and len(bad) == 1
        t_end = time.monotonic() + 20
        while len([h for h in handled if h[1] != b"probe"]) < 5 and time.monotonic() < t_end:
            inbox.wait("a")
            inbox.drain()
        assert [h for h in handled if h[1] != b"probe"] == [("t/bc", msg[i], enc, i - 1) for i in range(5)]
        assert inbox.batches == 4
        # the journal answers per seq, plain samples with their own links
        replies = [r.ok for r in rx.get("t/ba?from=60;to=73", timeout=10,
                                        consolidation=zenoh.ConsolidationMode.NONE) if r.ok is not None]
        assert [r.payload.to_bytes() for r in replies] == [msg[i] for i in (*range(60, 72), 73)]
        assert {str(r.encoding) for r in replies} == {enc}
        inbox.close()
