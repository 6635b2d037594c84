"""The recorder journals the bytes it received: its MCAP equals the offline runner's, channel by
channel and byte for byte, and a payload it must not journal is counted and dropped (no zenoh: the
recorder's intake is fed the codec messages of a `run_offline` file directly)."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from mcap.reader import make_reader

from schemas import codec
from schemas import messages as m
from schemas.errors import DecodeError
from schemas.keys import Keys
from schemas.messages import BY_SCHEMA_ID
from schemas.recording import RecordingWriter, read_frames
from schemas.recording_peek import peek
from services.diag import Diag
from services.recorder import RecorderSettings, RecorderStage

REC = "recordings/aces.mcap"
LIMIT = 40
FRAME, LABEL = "hiermap/ugv1/frame", "hiermap/ugv1/label"


@pytest.fixture(scope="module")
def offline_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from services.offline import run_offline

    out = tmp_path_factory.mktemp("journal") / "offline.mcap"
    run_offline(REC, out, limit=LIMIT)
    return out


def channels(path: Path) -> dict[str, tuple[tuple, list[tuple[int, int, int, bytes]]]]:
    """topic -> ((encoding, schema name, schema data, metadata), [(log, publish, sequence, data)])."""
    msgs: dict[str, list] = defaultdict(list)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        meta = {
            ch.topic: (ch.message_encoding, summary.schemas[ch.schema_id].name,
                       summary.schemas[ch.schema_id].data, dict(ch.metadata))
            for ch in summary.channels.values()
        }
        for _s, ch, msg in reader.iter_messages(log_time_order=False):
            msgs[ch.topic].append((msg.log_time, msg.publish_time, msg.sequence, msg.data))
    return {t: (meta[t], sorted(msgs[t])) for t in meta}


def codec_messages(path: Path) -> list[tuple[str, bytes, str, int]]:
    """(key, payload, encoding, seq) of every typed message but the run's diag, in file order."""
    out = []
    with open(path, "rb") as f:
        for _s, ch, msg in make_reader(f).iter_messages(log_time_order=True):
            if ch.message_encoding == codec.CODEC_NAME and not ch.topic.endswith("/diag"):
                cls = BY_SCHEMA_ID[ch.metadata["schema"]]
                out.append((ch.topic, msg.data, codec.encoding_string(cls), msg.sequence))
    return out


def recorder(output: Path | None) -> RecorderStage:
    stage = RecorderStage(RecorderSettings(output=str(output) if output else None), Keys("hiermap", "ugv1"))
    stage.runtime = SimpleNamespace(diag=Diag("recorder", "ugv1"))  # the intake only touches diag
    if output is not None:
        stage.writer = RecordingWriter(output, vehicle="ugv1", metadata={"source": "hiermap recorder"})
    return stage


def test_recorder_file_equals_the_offline_runners_byte_for_byte(offline_run: Path, tmp_path: Path) -> None:
    msgs = codec_messages(offline_run)
    # live order: the outputs of a seq may arrive before its frame (they wait for its stamp), and a
    # restarted producer republishes what was there (duplicates, dropped)
    by_seq: dict[int, list] = defaultdict(list)
    for item in msgs:
        by_seq[item[3]].append(item)
    live = [x for s in sorted(by_seq) for x in sorted(by_seq[s], key=lambda x: x[0] == FRAME)]
    live += msgs[: len(msgs) // 3]
    out = tmp_path / "recorder.mcap"
    stage = recorder(out)
    for key, payload, encoding, _seq in live:
        stage.ingest(key, payload, encoding)
    stage.close()
    assert stage.runtime.diag.extra["duplicates"] == len(msgs) // 3
    assert not stage.runtime.diag.rejected
    ours, theirs = channels(out), channels(offline_run)
    assert set(theirs) - set(ours) == {"/ugv1/graph", "hiermap/ugv1/diag"}  # the offline run's own
    assert {"hiermap/ugv1/frame", "hiermap/ugv1/belief", "/ugv1/scan", "/ugv1/odom"} <= set(ours)
    for topic, (meta, records) in ours.items():
        assert meta == theirs[topic][0], topic
        assert records == theirs[topic][1], topic  # log time, publish time, sequence, bytes


def bad_payloads(frame: m.Frame, label: m.Label) -> list[tuple[str, bytes, str, str]]:
    """(key suffix, payload, encoding, rejection reason) the recorder refuses with or without a file."""
    enc_f, enc_l = codec.encoding_string(m.Frame), codec.encoding_string(m.Label)
    good = codec.encode(frame)
    return [
        ("frame", b"\x00garbage", enc_f, "decode"),
        ("frame", b"", enc_f, "decode"),
        ("frame", good[:-8], enc_f, "decode"),  # truncated
        ("frame", good + b"\0" * 8, enc_f, "decode"),  # trailing bytes
        ("frame", codec.encode(label), enc_f, "decode"),  # a label's bytes under a frame's encoding
        ("frame", good, enc_l, "schema"),  # the encoding names another schema
        ("label", codec.encode(label), enc_l.replace("/1", "/9"), "schema"),  # another version
        ("frame", codec.encode(frame.model_copy(update={"vehicle": "ugv9"})), enc_f, "invalid"),
        ("nosuch/key", good, enc_f, "decode"),  # a key that carries no known message
    ]


@pytest.mark.parametrize("with_file", [True, False], ids=["file", "history-only"])
def test_a_bad_payload_is_counted_and_journaled_nowhere(offline_run: Path, tmp_path: Path,
                                                        with_file: bool) -> None:
    msgs = codec_messages(offline_run)
    frames = [codec.decode(p, m.Frame) for k, p, _e, _s in msgs if k == FRAME]
    labels = [codec.decode(p, m.Label) for k, p, _e, _s in msgs if k == LABEL]
    out = tmp_path / "rec.mcap" if with_file else None
    stage = recorder(out)
    bad = bad_payloads(frames[5], labels[5])
    for key, payload, encoding, _seq in msgs[: len(msgs) // 2]:
        stage.ingest(key, payload, encoding)
    for suffix, payload, encoding, _reason in bad:
        stage.ingest(f"hiermap/ugv1/{suffix}", payload, encoding)
    for key, payload, encoding, _seq in msgs[len(msgs) // 2 :]:
        stage.ingest(key, payload, encoding)
    diag = stage.runtime.diag
    want: dict[str, int] = defaultdict(int)
    for *_rest, reason in bad:
        want[reason] += 1
    assert dict(diag.rejected) == want
    assert diag.received == len(msgs) + len(bad) and diag.processed == len(msgs)
    journaled = {(k, p) for k, by_seq in stage.store.items() for items in by_seq.values() for p, _e in items}
    assert journaled == {(k, p) for k, p, _e, _s in msgs}  # every good payload, no bad one
    if with_file:
        stage.close()
        frame_bytes = [r[3] for r in channels(out)["hiermap/ugv1/frame"][1]]
        assert frame_bytes == [p for k, p, _e, _s in msgs if k == FRAME]
        assert [f.seq for f in read_frames(out)] == list(range(LIMIT))  # the file reads back


def test_with_a_file_the_values_are_checked_too(offline_run: Path, tmp_path: Path) -> None:
    """A header-valid frame with NaN odometry or another beam count would make the file unreadable:
    with a file it is rejected (decode / invalid); without one it is served to history consumers,
    which decode and refuse it (the recorder does not check values it does not use), next to the real
    frame of its seq, never instead of it. With a file a second, different frame at a seq is refused
    (the readers refuse a file with two frames at one seq)."""
    msgs = codec_messages(offline_run)
    frames = [(p, codec.decode(p, m.Frame)) for k, p, _e, _s in msgs if k == FRAME]
    payload, frame = frames[3]
    raw = frame.odom_delta.tobytes()
    i = payload.rindex(raw)
    nan_frame = payload[:i] + np.array([np.nan, 0.0, 0.0]).tobytes() + payload[i + len(raw) :]
    short = codec.encode(frame.model_copy(update={"seq": LIMIT, "ranges_m": frame.ranges_m[:90]}))
    other = codec.encode(frame.model_copy(update={"stamp_s": frame.stamp_s + 1.0}))  # valid, seq 3 again
    enc = codec.encoding_string(m.Frame)
    for out, rejected in ((tmp_path / "rec.mcap", {"decode": 1, "invalid": 2}), (None, {})):
        stage = recorder(out)
        for p, _f in frames:
            stage.ingest("hiermap/ugv1/frame", p, enc)
        stage.ingest("hiermap/ugv1/frame", nan_frame, enc)
        stage.ingest("hiermap/ugv1/frame", short, enc)
        stage.ingest("hiermap/ugv1/frame", other, enc)
        assert dict(stage.runtime.diag.rejected) == rejected
        held = stage.store[FRAME]
        if out is not None:
            stage.close()
            assert len(list(read_frames(out))) == LIMIT
            assert all(len(held[s]) == 1 for s in range(LIMIT))
        else:  # kept next to, not instead of, the real frames (their consumers refuse or pick)
            assert held[3][0][0] == payload and len(held[3]) == 3 and len(held[LIMIT]) == 1


def test_a_forged_first_frame_does_not_lock_the_recorder_out(offline_run: Path, tmp_path: Path) -> None:
    """The recorder has no joiner: its size reference is the lowest seq journaled. A forged frame
    with another beam count at a far-future seq, received before the real stream, is journaled next
    to it (it came first and nothing is below it) but the real frames all are too, and once they
    are, a wrong-size frame at any seq is refused."""
    msgs = codec_messages(offline_run)
    frames = [codec.decode(p, m.Frame) for k, p, _e, _s in msgs if k == FRAME]
    enc = codec.encoding_string(m.Frame)
    far = codec.encode(frames[3].model_copy(update={"seq": 10**6, "ranges_m": frames[3].ranges_m[:90]}))
    late = codec.encode(frames[3].model_copy(update={"seq": LIMIT + 5, "ranges_m": frames[3].ranges_m[:90]}))
    out = tmp_path / "rec.mcap"
    stage = recorder(out)
    assert stage.ingest(FRAME, far, enc) == 10**6
    for key, payload, encoding, _seq in msgs:
        stage.ingest(key, payload, encoding)
    assert stage.ingest(FRAME, late, enc) is None
    assert dict(stage.runtime.diag.rejected) == {"invalid": 1}
    stage.close()
    assert [f.seq for f in read_frames(out)] == [*range(LIMIT), 10**6]
    assert frame_bytes(out) == [p for k, p, _e, _s in msgs if k == FRAME] + [far]


def frame_bytes(path: Path) -> list[bytes]:
    return [r[3] for r in sorted(channels(path)[FRAME][1], key=lambda r: codec.decode(r[3], m.Frame).seq)]


def test_peek_reads_the_header_scalars_of_every_message_kind(offline_run: Path) -> None:
    seen = set()
    for _key, payload, _enc, _seq in codec_messages(offline_run):
        cls = BY_SCHEMA_ID[codec.decode_any(payload).SCHEMA_ID]
        msg = codec.decode(payload, cls)
        fields = peek(payload, cls)
        assert (fields["seq"], fields["vehicle"]) == (msg.seq, msg.vehicle)
        seen.add(cls.__name__)
    assert {"Frame", "Label", "EigenFrame", "EigenModel", "Belief", "Verification"} <= seen
    label = next(p for k, p, _e, _s in codec_messages(offline_run) if k == LABEL)
    with pytest.raises(DecodeError, match="schema 'hiermap.Label/1' is not 'hiermap.Frame/1'"):
        peek(label, m.Frame)
    bad_seq = codec.encode(codec.decode(label, m.Label).model_copy(update={"seq": -3}))
    with pytest.raises(DecodeError, match=r"Label.seq: -3 is not an integer >= 0"):
        peek(bad_seq, m.Label)


class Raw(bytes):
    def to_bytes(self) -> bytes:  # like zenoh.ZBytes
        return bytes(self)


class FakeJournals:
    """The producers' `Output` journals as `StageRuntime.get_all` serves them (`?from=`, `?last=`),
    with each sample's chain attachment; records the selectors asked."""

    def __init__(self, msgs: list[tuple[str, bytes, str, int]]):
        self.by_key: dict[str, list[tuple[int, bytes, str, int]]] = defaultdict(list)
        last: dict[str, int] = {}
        prev: dict[str, int] = {}
        for key, payload, encoding, seq in msgs:
            if last.get(key, -1) != seq:
                prev[key] = last.get(key, -1)
                last[key] = seq
            self.by_key[key].append((seq, payload, encoding, prev[key]))
        self.asked: list[str] = []

    def get_all(self, selector: str):
        from schemas.keys import key_matches

        self.asked.append(selector)
        expr, _, params = selector.partition("?")
        name, _, value = params.partition("=")
        for key, items in self.by_key.items():
            if not key_matches(expr, key):
                continue
            seqs = sorted({s for s, *_ in items})
            keep = set(seqs[-int(value):]) if name == "last" else {s for s in seqs if s >= int(value)}
            for seq, payload, encoding, prev in items:
                if seq in keep:
                    yield SimpleNamespace(key_expr=key, payload=Raw(payload), encoding=encoding,
                                          attachment=Raw(str(prev).encode()))


def test_a_resync_fetches_each_key_from_its_watermark_not_the_whole_journal(offline_run: Path) -> None:
    msgs = codec_messages(offline_run)
    journals = FakeJournals(msgs)
    stage = recorder(None)
    stage.resync(journals)  # start-up: nothing held, every journal from 0
    assert journals.asked == ["hiermap/ugv1/**?from=0", "hiermap/uav/*/image?from=0"]
    held = sum(len(v) for by_seq in stage.store.values() for v in by_seq.values())
    assert held == len(msgs)

    # live samples with losses (a router restart): beliefs 10..14 and the last 3 frames never arrive
    lost = {("hiermap/ugv1/belief", s) for s in range(10, 15)} | {(FRAME, s) for s in range(LIMIT - 3, LIMIT)}
    stage = recorder(None)
    for key, items in journals.by_key.items():
        for seq, payload, encoding, prev in items:
            if (key, seq) not in lost:
                stage.ingest(key, payload, encoding, prev)
    journals.asked.clear()
    stage.resync(journals)
    assert journals.asked[0] == "hiermap/ugv1/**?last=1"
    assert sorted(journals.asked[1:]) == sorted(
        ["hiermap/ugv1/belief?from=10", f"{FRAME}?from={LIMIT - 3}", "hiermap/uav/*/image?from=0"]
    )
    got = {(k, p) for k, by_seq in stage.store.items() for items in by_seq.values() for p, _e in items}
    assert got == {(k, p) for k, p, _e, _s in msgs}
    assert stage.marks.get(FRAME) == LIMIT - 1 and stage.marks.get("hiermap/ugv1/belief") == LIMIT - 1
    journals.asked.clear()
    stage.resync(journals)  # nothing missing: the newest of each key only
    assert journals.asked == ["hiermap/ugv1/**?last=1", "hiermap/uav/*/image?from=0"]


def test_the_fast_mcap_add_message_writes_the_librarys_bytes(offline_run: Path, tmp_path: Path) -> None:
    import io

    import mcap
    from mcap.writer import CompressionType, Writer

    from schemas.recording_mcap import FAST_MCAP_VERSIONS, McapWriter

    with open(offline_run, "rb") as f:
        records = [(ch.topic, ch.message_encoding, msg)
                   for _s, ch, msg in make_reader(f).iter_messages(log_time_order=False)]

    def write(cls: type) -> tuple[bytes, bool]:
        buf = io.BytesIO()
        w = cls(buf, compression=CompressionType.ZSTD, chunk_size=32 << 10)  # several chunks
        w.start(profile="", library="test")
        ids: dict[str, int] = {}
        for topic, encoding, msg in records:
            if topic not in ids:
                ids[topic] = w.register_channel(topic, encoding, w.register_schema(topic, "x", b"{}"))
            w.add_message(ids[topic], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        w.finish()
        return buf.getvalue(), getattr(w, "_fast", False)

    fast, used = write(McapWriter)
    assert used == (mcap.__version__ in FAST_MCAP_VERSIONS)
    assert fast == write(Writer)[0] and len(fast) > 3 * (32 << 10)


def test_watermarks_follow_the_chain_through_gaps_and_repeated_seqs() -> None:
    from services.journal import Watermarks

    w = Watermarks()
    assert not w and w.get("k") == -1
    w.add("k", 0, -1)
    w.add("k", 0, -1)  # a second message at seq 0 (e.g. two loop events): same link
    w.add("k", 3, 0)  # the producer skipped 1 and 2
    assert w.get("k") == 3
    w.add("k", 7, 5)  # 5 (after 3) is missing here: beyond the gap
    w.add("k", 9, 7)
    assert w.get("k") == 3
    w.add("k", 5, 3)  # the gap is filled: linked through 7 and 9
    assert w.get("k") == 9 and w.get("other") == -1
    w.add("k", 2, 0)  # an old link (a restarted producer's other history): no effect
    assert w.get("k") == 9 and bool(w)
