"""Unit tests of the service building blocks that need no network: seq joining, settings, wire
checks, selector parameters, size guards; and one-line CLI errors."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hiermap.errors import ConfigError, InputError
from services.common import VehicleGuard
from services.join import JoinOverflow, SeqJoiner
from services.settings import ServiceSettings, load_settings
from services.stage import parse_range

REC = str(Path(__file__).resolve().parents[1] / "recordings" / "aces.mcap")


def test_joiner_releases_in_seq_order_whatever_the_arrival_order() -> None:
    rng = np.random.default_rng(7)
    parts = [("frame", s, s - 1) for s in range(50)] + [("label", s, s - 1) for s in range(50)]
    order = rng.permutation(len(parts))
    j = SeqJoiner(("frame", "label"))
    released = []
    for i in order:
        stream, seq, prev = parts[i]
        j.add(stream, seq, f"{stream}{seq}", prev)
        released += [s for s, _ in j.pop_ready()]
    assert released == list(range(50))
    assert j.pending == {}


def test_joiner_releases_a_whole_fed_history_in_order_and_forgets_what_it_released() -> None:
    """The catch-up shape: a restarted stage is fed its inputs' whole history (here newest first,
    every message twice) before its first release; one `pop_ready` gives every seq in order, and
    the order index (`_heap`) keeps no more than what is pending. (Before the index, the smallest
    pending seq was a scan per release: 30,000 seqs took 9.4 s, docs/services.md.)"""
    n = 3000
    j = SeqJoiner(("frame", "label"), max_pending=10 * n)
    for seq in reversed(range(n)):
        for stream in ("label", "frame", "frame"):
            j.add(stream, seq, f"{stream}{seq}", seq - 1)
    assert j.duplicates == n and len(j.pending) == n
    assert [s for s, _ in j.pop_ready()] == list(range(n)) and j.pending == {}
    assert len(j._heap) <= 1  # the last released seq, dropped at the next look
    j.add("frame", n, "late", n - 1)  # the stream goes on
    assert j.head() == (n, {"frame": "late"}) and len(j._heap) == 1


def test_joiner_drops_duplicates_and_replays_from_a_restarted_upstream() -> None:
    j = SeqJoiner(("frame",))
    for s in range(5):
        j.add("frame", s, s, s - 1)
    assert [s for s, _ in j.pop_ready()] == [0, 1, 2, 3, 4]
    assert not j.add("frame", 2, "again", 1)  # restarted publisher, from the start
    assert j.add("frame", 5, 5, 4)
    assert not j.add("frame", 5, "copy", 4)
    assert j.duplicates == 2
    assert [p["frame"] for _, p in j.pop_ready()] == [5]


def test_joiner_skips_a_seq_its_producer_dropped_and_detects_a_lost_one() -> None:
    j = SeqJoiner(("frame", "label"))
    for s in range(4):
        j.add("frame", s, s, s - 1)
    j.add("label", 0, 0, -1)
    j.add("label", 2, 2, 0)  # the segmenter rejected frame 1: the label chain jumps over it
    assert [s for s, _ in j.pop_ready()] == [0, 2]
    assert j.skipped == 1
    j.add("frame", 5, 5, 4)  # frame 4 lost in transit: chain broken, nothing released, repair asked
    j.add("label", 3, 3, 2)
    assert [s for s, _ in j.pop_ready()] == [3]
    j.add("label", 5, 5, 3)
    assert list(j.pop_ready()) == [] and j.gap() == 4
    j.add("frame", 4, 4, 3)  # the repair brings it back; label 4 never existed: seq 4 is dropped
    assert [s for s, _ in j.pop_ready()] == [5] and j.gap() is None


def test_joiner_head_is_the_next_seq_in_line_before_it_is_complete() -> None:
    """`head()` (the eigenspace's early projection): the oldest pending seq once every earlier seq is
    consumed, complete or not; nothing while its chain is broken or when it is being skipped."""
    j = SeqJoiner(("frame", "label"))
    assert j.head() is None
    j.add("frame", 0, "f0", -1)
    assert j.head() == (0, {"frame": "f0"})  # its label is not there yet
    j.add("frame", 2, "f2", 1)
    assert j.head()[0] == 0  # frame 1 missing: seq 2 is not next
    j.add("label", 0, "l0", -1)
    assert [s for s, _ in j.pop_ready()] == [0]
    assert j.head() is None  # seq 2's frame chain points at 1, which is not consumed
    j.add("frame", 1, "f1", 0)
    assert j.head()[0] == 1
    j.add("label", 2, "l2", 0)  # the segmenter rejected frame 1: seq 1 is skipped, not next in line
    assert [s for s, _ in j.pop_ready()] == [2] and j.skipped == 1
    j.add("frame", 3, "f3", 2)
    assert j.head() == (3, {"frame": "f3"})


def test_joiner_waits_for_an_optional_part_and_bounds_memory() -> None:
    j = SeqJoiner(("eig",), ready=lambda seq, parts: seq != 1 or "model" in parts, max_pending=3)
    j.add("eig", 0, 0, -1)
    j.add("eig", 1, 1, 0)
    assert [s for s, _ in j.pop_ready()] == [0]
    j.add("model", 1, "m", None)
    assert [sorted(p) for _, p in j.pop_ready()] == [["eig", "model"]]
    with pytest.raises(JoinOverflow, match="pending"):
        for s in range(10, 20):
            j.add("eig", s, s, s - 1)


def test_settings_from_env_and_cli_with_one_line_errors(monkeypatch) -> None:
    monkeypatch.setenv("HIERMAP_VEHICLE", "ugv7")
    assert load_settings(ServiceSettings).vehicle == "ugv7"
    assert load_settings(ServiceSettings, vehicle="ugv2", connect=None).vehicle == "ugv2"
    with pytest.raises(ConfigError, match=r"vehicle='a/b'.*--vehicle"):
        load_settings(ServiceSettings, vehicle="a/b")
    with pytest.raises(ConfigError, match="replay"):
        load_settings(ServiceSettings, replay="x.mcap")  # an ingest option given to another service
    # a setting the command line has no option for is named by its environment variable only
    from services.verify import VerifySettings

    monkeypatch.setenv("HIERMAP_DEFER_ABOVE_HZ", "fast")
    with pytest.raises(ConfigError, match=r"defer_above_hz='fast'.*\(env HIERMAP_DEFER_ABOVE_HZ\)$"):
        load_settings(VerifySettings, vehicle=None)


def test_history_selector_parameters() -> None:
    assert parse_range({"from": "3", "to": "9"}) == (3, 9, None)
    assert parse_range({"last": "1"}) == (None, None, 1)
    with pytest.raises(InputError, match="from='x'"):
        parse_range({"from": "x"})


def test_wire_rejects_wrong_schema_and_version_before_parsing() -> None:
    from schemas import codec
    from schemas import messages as m
    from services import wire

    label = m.Label(
        vehicle="ugv1",
        seq=3,
        submap_id=0,
        node_id=0,
        submap_shift=False,
        node_shift=False,
        shift_reason="",
        delta_app=0.0,
        delta_heading_rad=0.0,
        travelled_m=1.0,
        odom_pose=np.zeros(3),
    )
    payload, encoding = wire.encode(label)
    assert wire.decode(payload, encoding, m.Label) == label
    with pytest.raises(wire.WrongSchema, match="hiermap.Frame/1"):
        wire.decode(payload, encoding, m.Frame)
    with pytest.raises(wire.WrongSchema):
        wire.decode(payload, encoding.replace("/1", "/2"), m.Label)
    with pytest.raises(InputError):
        wire.decode(b"junk", codec.encoding_string(m.Label), m.Label)


def _frame(seq: int, beams: int, vehicle: str = "ugv1") -> Any:
    f = type("Frame", (), {})()  # the guard reads the class name, vehicle, seq and the array sizes
    f.__dict__.update(vehicle=vehicle, seq=seq, ranges_m=np.zeros(beams))
    return f


def test_guard_takes_its_size_reference_from_the_first_message_consumed() -> None:
    from types import SimpleNamespace as NS

    g = VehicleGuard("ugv1")
    forged = _frame(10**6, 90)
    g.check("frame", forged)  # received first: no reference yet, and receiving never sets one
    g.check("frame", _frame(0, 180))
    g.admit("frame", _frame(0, 180))  # consumed first in seq order: the reference
    with pytest.raises(InputError, match=r"frame seq=1000000: ranges_m gives beams 90, .*\(seq 0, .*has 180"):
        g.admit("frame", forged)  # if ever consumed
    with pytest.raises(InputError, match="beams 90"):
        g.check("frame", _frame(7, 90))  # once known, a wrong size is refused at receive time too
    g.admit("frame", _frame(1, 180))
    with pytest.raises(InputError, match="ugv9"):
        g.check("label", NS(vehicle="ugv9", seq=1))
    model = type("EigenModel", (), {})()
    model.__dict__.update(vehicle="ugv1", seq=22, mean=np.zeros(64), basis=np.zeros((64, 12)))
    g.admit("model", model)
    model.__dict__.update(seq=100, mean=np.zeros(62), basis=np.zeros((62, 12)))
    with pytest.raises(InputError, match=r"model seq=100: mean/basis give \(d, λ\) \(62, 12\).*\(64, 12\)"):
        g.admit("model", model)
    # without a joiner (the recorder): the lowest seq held is the reference, a lower one replaces it
    r = VehicleGuard("ugv1")
    r.admit_unordered("frame", forged)
    r.admit_unordered("frame", _frame(0, 180))
    r.admit_unordered("frame", _frame(1, 180))
    with pytest.raises(InputError, match=r"seq=5: ranges_m gives beams 90, .*\(seq 0,"):
        r.admit_unordered("frame", _frame(5, 90))


class _Sent:
    """Stands in for a runtime `Output`: what was staged or put, per seq."""

    def __init__(self) -> None:
        self.seqs: list[int] = []
        self.payloads: list[tuple[bytes, str]] = []

    def stage(self, seq: int, payload: bytes, encoding: str) -> None:
        self.seqs.append(seq)
        self.payloads.append((payload, encoding))

    put = stage

    def flush(self) -> None:
        pass


def test_a_forged_first_frame_neither_sets_the_size_reference_nor_locks_the_stream_out() -> None:
    """The segmentation stage's runtime (no network: `_accept` and `_drain_ready` fed directly) gets,
    before the real replay, forged 90-beam frames: one at a far-future seq with a plausible chain link
    (never consumed), one without a link (refused on receipt: not part of any chain), one at seq 5
    (consumed when seq 5 comes: refused there, seq 5 skipped with a marker, the real copy of seq 5
    having been dropped as a second copy). The labels are the in-process Segmenter's on the real
    frames without seq 5, and a restarted process that catches up on the same history gives them
    again."""
    from hiermap.segmentation import Segmenter
    from schemas import messages as m
    from schemas.keys import Keys
    from schemas.recording import read_frames
    from services import wire
    from services.segmentation import SegmentationStage
    from services.stage import StageRuntime

    frames = list(read_frames(REC))[:12]
    settings = ServiceSettings()
    runtime = StageRuntime(SegmentationStage(settings, Keys()), settings, Keys())
    labels, skips = _Sent(), _Sent()
    runtime.outputs, runtime.skip_output = {"label": labels, "skip": skips}, skips

    def item(f: Any, prev: int | None, beams: int | None = None) -> tuple:
        msg = m.Frame.from_core(f)
        if beams is not None:
            msg = msg.model_copy(update={"ranges_m": msg.ranges_m[:beams]})
        return ("frame", *wire.encode(msg), prev, 0.0)

    far = dataclasses.replace(frames[0], seq=10**6)
    forged = [item(far, 10**6 - 1, 90), item(far, None, 90), item(frames[5], 4, 90)]
    for it in forged:
        runtime._accept(it)
    runtime._drain_ready()
    assert labels.seqs == [] and runtime.diag.rejected == {"invalid": 1}  # the link-less one
    for f in frames:
        runtime._accept(item(f, f.seq - 1))
        runtime._drain_ready()
    segmenter = Segmenter()
    want = [m.Label.from_core(segmenter.step(f)) for f in frames if f.seq != 5]
    got = [wire.decode(p, e, m.Label) for p, e in labels.payloads]
    assert got == want and labels.seqs == [f.seq for f in frames if f.seq != 5]
    assert skips.seqs == [5] and runtime.diag.rejected == {"invalid": 2}
    assert runtime.logic.guard.sizes == {"frame": (180,)} and runtime.logic.guard.ref_seq == {"frame": 0}
    assert list(runtime.joiner.pending) == [10**6]  # held, never consumed: it changed nothing
    # a restart (kill -9): a fresh process catches up, every message of the history fed before the
    # first drain (`_catch_up`), here newest first with the forged ones among them: the reference is
    # re-established from seq 0, the same labels come out
    again = StageRuntime(SegmentationStage(settings, Keys()), settings, Keys())
    labels2, skips2 = _Sent(), _Sent()
    again.outputs, again.skip_output = {"label": labels2, "skip": skips2}, skips2
    history = [item(f, f.seq - 1) for f in frames]
    for it in [*history[::-1][:6], *forged, *history[::-1][6:]]:
        again._accept(it)
    again._drain_ready()
    assert labels2.payloads == labels.payloads and skips2.seqs == [5]
    assert again.logic.guard.ref_seq == {"frame": 0}


def test_drain_ready_works_in_time_slices_but_catch_up_takes_all() -> None:
    """`_drain_ready` stops after its slice (here 0 s: one seq per call) and says more may be ready,
    so a stage with a long backlog (verify) drains its inbox between slices; the order is the seq
    order whatever the slices; `slice_s=None` (catch-up, resync) processes everything at once."""
    from schemas.keys import Keys
    from services.stage import StageLogic, StageRuntime

    class Probe(StageLogic):
        name = "probe"

        def __init__(self) -> None:
            self.seen: list[int] = []

        def required(self) -> tuple[str, ...]:
            return ("x",)

        def process(self, seq: int, parts: dict[str, Any]) -> list[tuple[str, Any]]:
            self.seen.append(seq)
            return []

    runtime = StageRuntime(Probe(), ServiceSettings(), Keys())
    skips = _Sent()
    runtime.outputs, runtime.skip_output = {"skip": skips}, skips
    for seq in range(6):
        runtime.joiner.add("x", seq, object(), seq - 1)
    assert runtime._drain_ready(slice_s=0.0) and runtime.logic.seen == [0]
    assert runtime._drain_ready(slice_s=0.0) and runtime.logic.seen == [0, 1]
    assert not runtime._drain_ready(slice_s=None) and runtime.logic.seen == list(range(6))
    assert not runtime._drain_ready() and not runtime.joiner.pending


def _eig(seq: int, lam: int) -> Any:
    e = type("EigenFrame", (), {})()
    e.__dict__.update(vehicle="ugv1", seq=seq, w=np.zeros(lam))
    return e


def _model(seq: int, d: int) -> Any:
    mo = type("EigenModel", (), {})()
    mo.__dict__.update(vehicle="ugv1", seq=seq, mean=np.zeros(d), basis=np.zeros((d, 12)))
    return mo


def test_a_refused_optional_part_is_dropped_unless_its_seq_needs_it() -> None:
    """bayes-like joiner (eigenframe required, model optional; seq 3 is a rebuild that needs its
    model): a forged model of another d at seq 2 is dropped at consume time and seq 2 runs without
    it; the forged one at the rebuild seq 3 has taken the real one's place (the joiner keeps the
    first copy), so seq 3 is skipped with a marker; a forged eigenframe of another λ at seq 5
    (required) skips seq 5."""
    from schemas.keys import Keys
    from services.stage import StageLogic, StageRuntime

    class Probe(StageLogic):
        name = "probe"

        def __init__(self) -> None:
            self.guard = VehicleGuard("ugv1")
            self.seen: list[tuple[int, list[str]]] = []

        def required(self) -> tuple[str, ...]:
            return ("eigenframe",)

        def ready(self, seq: int, parts: dict[str, Any]) -> bool:
            return seq != 3 or "model" in parts

        def process(self, seq: int, parts: dict[str, Any]) -> list[tuple[str, Any]]:
            self.seen.append((seq, sorted(parts)))
            return []

    settings = ServiceSettings()
    runtime = StageRuntime(Probe(), settings, Keys())
    skips = _Sent()
    runtime.outputs, runtime.skip_output = {"skip": skips}, skips
    j = runtime.joiner
    for seq, model in ((1, _model(1, 64)), (2, _model(2, 62)), (3, _model(3, 62))):
        j.add("model", seq, model, seq - 1)
    assert not j.add("model", 3, _model(3, 64), 2)  # the real copy comes second: dropped
    for seq in range(7):
        j.add("eigenframe", seq, _eig(seq, 40 if seq == 5 else 12), seq - 1)
    runtime._drain_ready()
    assert runtime.logic.seen == [(0, ["eigenframe"]), (1, ["eigenframe", "model"]), (2, ["eigenframe"]),
                                  (4, ["eigenframe"]), (6, ["eigenframe"])]
    assert skips.seqs == [3, 5] and runtime.diag.rejected == {"invalid": 3}
    assert runtime.logic.guard.sizes == {"eigenframe": (12,), "model": (64, 12)}


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["service", "nosuch"], "service 'nosuch' is not one of"),
        (["service", "ingest", "--connect", "tcp/127.0.0.1:1"], "nothing to replay"),
        (["service", "segmentation", "--connect", "tcp/127.0.0.1:1"], "cannot open a zenoh session"),
        (["query", "node", "--connect", "tcp/127.0.0.1:1"], "cannot open a zenoh session"),
        (["router", "--set", "x"], "--set 'x': give KEY=JSON"),
        (["router", "--set", "transport/nosuch=1"], "zenoh config transport/nosuch=1 rejected"),
        (["up", "--replay", "no/such.mcap"], "does not exist"),
        # up checks its options with the ingest's own settings before starting any process
        (["up", "--replay", "recordings/aces.mcap", "--rate", "0"], "rate '0' must be 'max' or a positive"),
        (["up", "--replay", "recordings/aces.mcap", "--limit", "0"], "setting limit=0"),
        (["up", "--replay", "recordings/aces.mcap", "--vehicles", "ugv1,a b"], "'a b' is not a vehicle name"),
        # the benches check their recording and options before starting any process
        (["bench", "pipeline", "no/such.mcap"], "recording 'no/such.mcap' does not exist"),
        (["bench", "pipeline", "recordings/aces.mcap", "--hz", "0"], "--hz 0.0: the replay's frame rate"),
        (["bench", "pipeline", "recordings/aces.mcap", "--latency-frames", "0"], "--latency-frames 0"),
        (["bench", "hops", "README.md"], "not a readable MCAP recording"),
        (["bench", "fleet", "recordings/aces.mcap", "--limit", "0"], "--limit 0: give at least 1 frame"),
    ],
)
def test_cli_errors_are_one_line(args: list[str], message: str) -> None:
    res = subprocess.run(
        [sys.executable, "-m", "services.cli", *args], capture_output=True, text=True, timeout=60
    )
    assert res.returncode == 2, res.stderr
    assert message in res.stderr and "Traceback" not in res.stderr
    assert ".rs:" not in res.stderr, res.stderr  # no Rust source locations from zenoh's errors


def test_cli_help_teaches() -> None:
    for cmd in (["router"], ["service"], ["up"], ["query", "node"], ["status"], ["bench", "pipeline"]):
        res = subprocess.run(
            [sys.executable, "-m", "services.cli", *cmd, "--help"], capture_output=True, text=True, timeout=60
        )
        assert res.returncode == 0 and "Example" in res.stdout, (cmd, res.stdout[-300:])


def test_the_wire_carries_every_field_the_stages_pass_each_other() -> None:
    """The distributed outputs can only equal the offline ones if every core field a stage hands to
    the next survives `from_core` → codec → `to_core` (a field the wire drops changes the result)."""
    from pathlib import Path

    from hiermap.pipeline import HierMapper
    from schemas import codec
    from schemas import messages as m
    from schemas.recording import read_frames

    rec = Path(__file__).resolve().parents[1] / "recordings" / "aces.mcap"
    mapper = HierMapper()
    lost: set[str] = set()
    kinds: set[str] = set()
    for frame in list(read_frames(rec))[:120]:
        out = mapper.step(frame)
        pairs = [
            (frame, m.Frame),
            (out.label, m.Label),
            (out.eigenframe, m.EigenFrame),
            (out.belief, m.Belief),
        ]
        pairs += [(out.model, m.EigenModel)] if out.model is not None else []
        pairs += [(e, m.LoopEvent) for e in out.loop_events]
        assert out.verification is not None  # the default config runs the verify stage
        pairs += [(out.verification, m.Verification)]
        kinds.add("verified" if out.verification.matched_seq >= 0 else "unverified")
        for core, cls in pairs:
            back = codec.decode(codec.encode(cls.from_core(core)), cls).to_core()
            for f in dataclasses.fields(core):
                a, b = getattr(core, f.name), getattr(back, f.name)
                same = (a is None and b is None) or (
                    a is not None and b is not None and np.array_equal(np.asarray(a), np.asarray(b))
                )
                if not same and f.name != "vehicle":
                    lost.add(f"{type(core).__name__}.{f.name}")
    assert not lost, f"fields changed or dropped by the wire: {sorted(lost)}"
    assert kinds == {"verified", "unverified"}  # both shapes of a Verification went over the wire


def test_parent_watch_notices_a_dead_supervisor() -> None:
    import os

    from services.stage import parent_alive

    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait(30)
    assert parent_alive(os.getpid()) and parent_alive(None)
    assert not parent_alive(child.pid)  # reaped: that pid is gone (not reused this quickly)


def test_uav_loads_a_georeferenced_png(tmp_path) -> None:
    import cv2

    from services.uav import UavSettings, load_image

    px = (np.arange(12 * 20 * 3) % 251).astype(np.uint8).reshape(12, 20, 3)
    path = tmp_path / "top.png"
    cv2.imwrite(str(path), px[:, :, ::-1])  # OpenCV writes BGR
    img = load_image(UavSettings(image=str(path), origin_x=5.0, origin_y=-2.0, m_per_px=0.25))
    assert np.array_equal(img.pixels, px) and img.m_per_px == 0.25
    assert np.array_equal(img.origin_xy_m, [5.0, -2.0])
    with pytest.raises(InputError, match="not a readable"):
        load_image(UavSettings(image=str(tmp_path / "missing.png")))


def test_a_second_signal_inside_the_first_handler_does_not_deadlock() -> None:
    import signal
    import threading

    from services.stage import install_stop_handlers

    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        stop = threading.Event()
        install_stop_handlers(stop)
        handler = signal.getsignal(signal.SIGINT)
        real_set, calls = stop.set, []

        def set_hit_by_a_second_signal() -> None:  # SIGINT again while Event.set() holds its lock
            calls.append(1)
            handler(signal.SIGINT, None)
            real_set()

        stop.set = set_hit_by_a_second_signal  # type: ignore[method-assign]
        handler(signal.SIGTERM, None)
        assert stop.is_set() and calls == [1]
    finally:
        for s, h in saved.items():
            signal.signal(s, h)


def test_verify_stage_adapter_equals_the_pipeline_and_stays_quiet_when_disabled(tmp_path) -> None:
    """The verify service's stage object, fed the wire messages of the offline pipeline's frames,
    labels and beliefs, publishes exactly `StepOutput.verification`; disabled, it publishes nothing."""
    from pathlib import Path

    from hiermap.pipeline import HierMapper
    from schemas import messages as m
    from schemas.keys import Keys
    from schemas.recording import read_frames
    from services.verify import VerifySettings, VerifyStage

    rec = Path(__file__).resolve().parents[1] / "recordings" / "aces.mcap"
    frames = list(read_frames(rec))[:80]
    mapper = HierMapper()
    outs = [mapper.step(f) for f in frames]
    off = tmp_path / "off.json"
    off.write_text('{"verify": {"enabled": false}}')
    stage = VerifyStage(VerifySettings(), Keys())
    quiet = VerifyStage(VerifySettings(pipeline_config=str(off)), Keys())
    assert set(stage.inputs()) == {"frame", "label", "belief"}
    assert stage.outputs() == {"verification": Keys().verify}
    got = []
    for f, o in zip(frames, outs, strict=True):
        parts = {"frame": m.Frame.from_core(f), "label": m.Label.from_core(o.label),
                 "belief": m.Belief.from_core(o.belief)}
        for stream, msg in parts.items():  # what the runtime does on receipt, then when consumed
            stage.guard_for(stream).check(stream, msg)
            stage.validate(stream, msg)
            stage.guard_for(stream).admit(stream, msg)
        got += stage.process(f.seq, parts)
        assert quiet.process(f.seq, parts) == []
    assert got == [("verification", m.Verification.from_core(o.verification)) for o in outs]
    assert stage.verified == sum(o.verification.node_id >= 0 for o in outs) > 0
    assert stage.belief_seq == frames[-1].seq and quiet.enabled is False
    with pytest.raises(InputError, match="ugv9"):  # another vehicle's belief
        stage.guard_for("belief").check("belief", m.Belief.from_core(outs[0].belief, vehicle="ugv9"))


def test_burst_gate_holds_a_burst_until_it_ends_and_never_a_paced_stream() -> None:
    """Verify's queue is held while beliefs come faster than `above_hz`, released once no belief
    came for window/above_hz seconds or when the backlog reaches its bound; 75 Hz never holds."""
    from services.burst import BurstGate

    now = [0.0]
    clock = lambda: now[0]  # noqa: E731
    paced = BurstGate(200.0, 1000, clock=clock)
    for _ in range(300):  # a live 75 Hz sensor, however far verify trails
        now[0] += 1 / 75
        paced.arrived()
        assert not paced.hold(backlog=500)
    assert paced.bursts == 0

    gate = BurstGate(200.0, 1000, clock=clock)
    t0 = now[0]
    held = []
    for _ in range(100):  # a --rate max replay: 1000 beliefs/s
        now[0] += 0.001
        gate.arrived()
        held.append(gate.hold(backlog=10))
    assert held.index(True) == 31 and all(held[31:])  # from the 32nd belief on
    assert not gate.hold(backlog=1000)  # the backlog bound: verify anyway
    assert gate.hold(backlog=999)
    t_last = now[0]
    while gate.hold(backlog=10):  # the burst is over: held until 32 beliefs span 0.16 s
        now[0] += 0.01
    assert now[0] - t_last == pytest.approx(0.16 - 0.031, abs=0.011)
    # held from the 32nd belief (t0 + 0.032) to now, in two holds: the bound ended the first
    assert gate.bursts == 2 and gate.held_s == pytest.approx(now[0] - (t0 + 0.032), abs=1e-9)
    off = BurstGate(0.0, 1000, clock=clock)  # defer_above_hz 0: never held
    for _ in range(100):
        off.arrived()
        assert not off.hold(backlog=10)


def test_hop_trace_is_off_by_default_and_dumps_its_events(tmp_path, monkeypatch) -> None:
    from services.common import HopTrace

    monkeypatch.delenv("HIERMAP_TRACE_DIR", raising=False)
    assert HopTrace.from_env("ugv1", "bayes") is None
    monkeypatch.setenv("HIERMAP_TRACE_DIR", str(tmp_path))
    trace = HopTrace.from_env("ugv1", "bayes")
    assert trace is not None
    trace.mark("p0", 3, 1.5)
    trace.mark("p1", 3)
    trace.dump()
    (path,) = tmp_path.glob("ugv1-bayes-*.json")
    events = json.loads(path.read_text())
    assert events[0] == ["p0", 3, 1.5] and events[1][:2] == ["p1", 3] and events[1][2] > 0


def test_hop_breakdown_reads_the_traces_of_every_service(tmp_path) -> None:
    """Synthetic traces with known gaps: every hop's median comes out (a row with two inputs counts
    from the later one), and the end-to-end row is the longest path; a seq without a belief is left
    out, the first copy of an event counts."""
    from services.bench import HOPS, hop_breakdown

    events: dict[str, list[tuple[str, int, float]]] = {}
    e2e = []
    for seq in range(5):
        t = {("ingest", "put:frame"): 100.0 + seq}
        for k, (_, src, b) in enumerate(HOPS):
            t[b] = max(t[a] for a in src) + (k + 1) * 1e-4  # hop k takes (k + 1) * 0.1 ms
        e2e.append((t[("ingest", "belief")] - t[("ingest", "put:frame")]) * 1e3)
        for (service, event), when in t.items():
            if seq == 4 and (service, event) == ("ingest", "belief"):
                continue  # no belief for seq 4
            events.setdefault(service, []).append((event, seq, when))
            events[service].append((event, seq, when + 1.0))  # a later duplicate (a republished seq)
    for service, evs in events.items():
        (tmp_path / f"ugv1-{service}-1.json").write_text(json.dumps(evs))
    (tmp_path / "ugv2-bayes-9.json").write_text(json.dumps([["p0", 0, 0.0]]))  # another vehicle
    rows = hop_breakdown(str(tmp_path))
    assert [r[0] for r in rows[:-1]] == [h[0] for h in HOPS]
    names = [r[0] for r in rows]
    assert "transport segmentation → bayes" in names and "eigenspace: project (early)" in names
    for k, (_, p50, p90, n) in enumerate(rows[:-1]):
        assert n == 4 and p50 == pytest.approx((k + 1) * 0.1) and p90 == pytest.approx(p50)
    assert rows[-1][1] == pytest.approx(e2e[2]) and rows[-1][1] < sum(r[1] for r in rows[:-1])


def test_a_chain_that_stays_broken_is_refetched_with_a_growing_interval(monkeypatch) -> None:
    """`_maybe_repair`: the first re-fetch 1 s after the last progress, then (nothing unblocked the
    chain, e.g. a forged part linking to a seq that never existed) 2, 4, 8 ... s apart up to
    REPAIR_MAX_S; after progress the interval is 1 s again."""
    from schemas.keys import Keys
    from services import stage as stage_mod
    from services.settings import ServiceSettings
    from services.stage import REPAIR_MAX_S, Input, StageLogic, StageRuntime

    class Logic(StageLogic):
        name = "t"

        def inputs(self) -> dict[str, Input]:
            return {"frame": Input("hiermap/ugv1/frame", object)}

    now = [100.0]
    monkeypatch.setattr(stage_mod.time, "monotonic", lambda: now[0])
    rt = StageRuntime(Logic(), ServiceSettings(), Keys("hiermap", "ugv1"))
    fetched: list[float] = []
    monkeypatch.setattr(rt, "_catch_up", lambda first, streams: fetched.append(now[0]))
    rt._last_progress = 99.0
    rt.joiner.add("frame", 5, "f5", 3)  # links to seq 3, which never comes: the chain stays broken
    for _ in range(1000):  # 0.5 s ticks of the main loop's housekeeping
        now[0] += 0.5
        rt._maybe_repair()
    gaps = [b - a for a, b in zip(fetched, fetched[1:], strict=False)]
    assert fetched[0] == 100.5 and gaps[:5] == [1.0, 2.0, 4.0, 8.0, 16.0]
    assert set(gaps[5:]) == {REPAIR_MAX_S}
    rt._last_progress = now[0]  # something was processed: back to 1 s
    n = len(fetched)
    for _ in range(6):
        now[0] += 0.5
        rt._maybe_repair()
    assert fetched[n:] == [rt._last_progress + 1.0, rt._last_progress + 2.0]


class _JournalObserver:
    """`wait_journaled`'s view of the network: the newest seqs the stages published and what the
    recorder journaled. Each of the waiter's polls (`cond.wait`, 0.1 s) lets verify publish `step`
    more verifications, journaled at once, up to `stuck_at` (a stage that stopped)."""

    def __init__(self, belief: int, verify: int, step: int, stuck_at: int = 10**9):
        self.belief_seq = {"ugv1": belief}
        self.verify_seq = {"ugv1": verify}
        self.step, self.stuck_at = step, stuck_at
        self.cond = self._Cond(self)

    class _Cond:
        def __init__(self, obs: _JournalObserver):
            self.obs, self.real = obs, threading.Condition()

        def __enter__(self) -> _JournalObserver._Cond:
            self.real.acquire()
            return self

        def __exit__(self, *exc: object) -> None:
            self.real.release()

        def wait(self, timeout: float) -> None:
            self.real.wait(timeout)  # nobody notifies: the waiter's own poll period
            obs = self.obs
            obs.verify_seq["ugv1"] = min(obs.verify_seq["ugv1"] + obs.step, obs.stuck_at)

    def history_last(self, vehicle: str, suffix: str) -> Any:
        seq = self.belief_seq[vehicle] if suffix == "belief" else self.verify_seq[vehicle]
        return dataclasses.make_dataclass("Item", ["seq"])(seq)


class _Group:
    def check(self) -> None:
        pass


def test_the_verify_tail_after_a_replay_may_take_long_but_not_stall() -> None:
    """`hiermap up` waits for verify's last verification for as long as verifications come (a long
    recording's tail takes minutes; it used to fail after 60 s in all), shows them in a bar, and
    fails with a one-line LaunchError only when nothing moved for the stall time."""
    from services.launcher import LaunchError
    from services.up import wait_journaled

    system = dataclasses.make_dataclass("System", ["observer", "group"])
    waits = [("ugv1", "belief", 99), ("ugv1", "verify", 99)]
    shown: list[int] = []
    obs = _JournalObserver(belief=99, verify=9, step=10)
    t0 = time.monotonic()
    wait_journaled(system(obs, _Group()), waits, lambda v, n: shown.append(n), stall_s=0.25)
    assert time.monotonic() - t0 > 0.25  # nine polls of 0.1 s, each with progress: longer than the stall
    assert shown[0] == 10 and shown[-1] == 100 and shown == sorted(shown)
    stuck = _JournalObserver(belief=99, verify=9, step=10, stuck_at=49)
    with pytest.raises(LaunchError, match="journal the verify of seq 99, and nothing moved for 0.25 s"):
        wait_journaled(system(stuck, _Group()), waits, lambda v, n: None, stall_s=0.25)
    assert stuck.verify_seq["ugv1"] == 49
