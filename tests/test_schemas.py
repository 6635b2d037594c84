"""Every wire message: exact codec / MCAP / core round trips, and rejection of bad payloads."""

from __future__ import annotations

import json
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hiermap import types as core
from hiermap.errors import HiermapError, InputError
from schemas import codec
from schemas import messages as m
from schemas.base import WireMessage
from schemas.errors import DecodeError, MessageError
from schemas.keys import Keys
from schemas.recording import RecordingWriter, read_messages

RNG = np.random.default_rng(7)


def core_examples() -> dict[str, Any]:
    """One core object per message type that has a core counterpart (same values on every call)."""
    n, lam, d = 4, 3, 50
    RNG = np.random.default_rng(7)  # noqa: N806 - shadows the module generator on purpose
    return {
        "Frame": core.Frame(
            seq=5,
            stamp_s=12.345678901,
            ranges_m=(RNG.random(361) * 8).astype(np.float32),
            angle_min_rad=-1.5707963,
            angle_increment_rad=0.0087266,
            max_range_m=8.0,
            odom_delta=RNG.normal(size=3),
            gt_pose=RNG.normal(size=3),
        ),
        "Label": core.Label(
            seq=5,
            submap_id=2,
            node_id=7,
            submap_shift=True,
            node_shift=True,
            shift_reason="appearance",
            delta_app=float("nan"),
            delta_heading_rad=0.25,
            travelled_m=3.5,
            odom_pose=RNG.normal(size=3),
        ),
        "EigenFrame": core.EigenFrame(seq=5, model_version=3, w=RNG.normal(size=lam)),
        "EigenModel": core.EigenModel(
            version=3,
            seq=5,
            mean=RNG.random(d),
            basis=RNG.normal(size=(d, lam)),
            submap_ids=np.arange(n, dtype=np.int64),
            submap_means=RNG.normal(size=(n, lam)),
            submap_spreads=RNG.random(n),
            submap_counts=RNG.integers(1, 50, n),
            vehicle="ugv1",
            eigenvalues=np.array([3.0, 2.0, 0.5]),
            node_ids=np.arange(2 * n, dtype=np.int64),
            node_means=RNG.normal(size=(2 * n, lam)),
            node_counts=RNG.integers(1, 20, 2 * n),
            exemplar_nodes=np.repeat(np.arange(2 * n, dtype=np.int64), 3),
            exemplar_w=RNG.normal(size=(6 * n, lam)),
        ),
        "Belief": core.Belief(
            seq=5,
            node_id=7,
            submap_id=2,
            prob=0.8,
            p_unmapped=0.1,
            relocalized=True,
            topk=(core.NodeProb(7, 0.8), core.NodeProb(3, 0.05)),
            hypothesis="open",
            hypothesis_node=3,
            confidence=0.4,
        ),
        "LoopEvent": core.LoopEvent(
            seq=5,
            kind="confirmed",
            query_node=9,
            matched_node=3,
            matched_submap=1,
            confidence=0.97,
            matched_vehicle="ugv2",
        ),
        "Verification": core.Verification(
            seq=5,
            node_id=7,
            submap_id=2,
            matched_seq=3,
            T_matched_scan=np.array([0.25, -0.125, 0.03]),
            inlier_ratio=0.9,
            rms_m=0.04,
            score=22.5,
            confidence=0.875,
        ),
        "SubmapConfiguration": core.SubmapConfiguration(
            version=2,
            submap_ids=np.arange(n, dtype=np.int64),
            poses=RNG.normal(size=(n, 3)),
            rel=RNG.normal(size=(n - 1, 3)),
            rel_cov=np.tile(np.eye(3) * 0.01, (n - 1, 1, 1)),
            loops=np.array([[0, 3]], dtype=np.int64),
            method="lcai",
            energy=float("nan"),
            vehicle="ugv1",
        ),
        "GeoImage": core.GeoImage(
            pixels=RNG.integers(0, 256, (9, 13, 3), dtype=np.uint8),
            origin_xy_m=np.array([10.5, -3.25]),
            m_per_px=0.3,
            rotation_rad=0.2,
            source="synthetic aerial",
        ),
    }


def wire_examples() -> dict[str, WireMessage]:
    cores = core_examples()
    out: dict[str, WireMessage] = {}
    for name, obj in cores.items():
        cls = getattr(m, name)
        out[name] = cls.from_core(obj, vehicle="uav1") if name == "GeoImage" else cls.from_core(obj)
    out["SubmapCloud"] = m.SubmapCloud.from_core(RNG.normal(size=(100, 2)), submap_id=2, seq=5, version=1)
    out["Diagnostics"] = m.Diagnostics(
        vehicle="ugv1",
        service="bayes",
        seq=5,
        stamp_s=1.5,
        counters={"frames": 10, "published": 9},
        rejected={"nan_ranges": 1},
        latency_count=9,
        latency_mean_ms=0.4,
        latency_p50_ms=0.3,
        latency_p99_ms=1.2,
        latency_max_ms=1.3,
    )
    out["NodeQueryReply"] = m.NodeQueryReply.from_core(cores["Belief"], stamp_s=2.0)
    out["BeliefEmptyTopk"] = m.Belief.from_core(
        core.Belief(seq=0, node_id=0, submap_id=0, prob=1.0, p_unmapped=1.0, relocalized=False)
    )
    out["VerificationNone"] = m.Verification.from_core(core.Verification(seq=6))  # nothing to verify
    out["FrameNoGt"] = m.Frame.from_core(
        core.Frame(
            seq=0,
            stamp_s=0.0,
            ranges_m=np.full(4, np.inf, np.float32),
            angle_min_rad=0.0,
            angle_increment_rad=0.1,
            max_range_m=4.0,
            odom_delta=np.zeros(3),
        )
    )
    return out


EXAMPLES = wire_examples()
NAMES = sorted(EXAMPLES)


def test_every_message_class_has_an_example() -> None:
    assert {type(e) for e in EXAMPLES.values()} == set(m.MESSAGE_CLASSES)


@pytest.mark.parametrize("name", NAMES)
def test_codec_round_trip_is_bit_exact(name: str) -> None:
    msg = EXAMPLES[name]
    data = codec.encode(msg)
    back = codec.decode(data, type(msg))
    assert back == msg
    assert codec.encode(back) == data
    assert codec.decode_any(data, codec.encoding_string(type(msg))) == msg
    assert codec.decode_any(data) == msg
    assert codec.decode_any(data, "application/octet-stream") == msg
    for k, v in msg.__dict__.items():  # equality is strict, but check arrays explicitly too
        if isinstance(v, np.ndarray):
            got = back.__dict__[k]
            assert got.dtype == v.dtype and got.shape == v.shape and got.tobytes() == v.tobytes(), k


@pytest.mark.parametrize("name", [n for n in NAMES if n in core_examples()])
def test_core_round_trip(name: str) -> None:
    obj = core_examples()[name]
    msg = EXAMPLES[name]
    back = codec.decode(codec.encode(msg), type(msg)).to_core()
    assert type(back) is type(obj)
    for field in obj.__dataclass_fields__:
        a, b = getattr(obj, field), getattr(back, field)
        if name == "GeoImage" and field == "pixels":
            assert a.shape == b.shape and a.tobytes() == b.tobytes()  # PNG is lossless; RGB preserved
        elif isinstance(a, np.ndarray):
            assert np.asarray(a).astype(b.dtype).tobytes() == b.tobytes(), field
        elif isinstance(a, float) and np.isnan(a):
            assert np.isnan(b)
        else:
            assert a == b, field


def test_grayscale_image_round_trips() -> None:
    img = core.GeoImage(
        pixels=RNG.integers(0, 256, (7, 5), dtype=np.uint8), origin_xy_m=np.zeros(2), m_per_px=1.0
    )
    back = codec.decode(codec.encode(m.GeoImage.from_core(img)), m.GeoImage).to_core()
    assert back.pixels.shape == (7, 5) and back.pixels.tobytes() == img.pixels.tobytes()


def test_mcap_round_trip_every_message(tmp_path: Path) -> None:
    keys = Keys()
    key_of = {
        m.Frame: keys.frame,
        m.Label: keys.label,
        m.EigenFrame: keys.eigen_frame,
        m.EigenModel: keys.eigen_model,
        m.Belief: keys.belief,
        m.LoopEvent: keys.loop,
        m.Verification: keys.verify,
        m.SubmapConfiguration: keys.map_config,
        m.SubmapCloud: keys.map_cloud(2),
        m.Diagnostics: keys.diag,
        m.NodeQueryReply: keys.query_node,
        m.GeoImage: keys.uav_image("uav1"),
    }
    path = tmp_path / "all.mcap"
    written = []
    with RecordingWriter(path, foxglove=False) as rec:
        for i, name in enumerate(NAMES):
            msg = EXAMPLES[name]
            rec.write_message(key_of[type(msg)], msg, stamp_s=1.0 + i)
            written.append((key_of[type(msg)], 1.0 + i, msg))
    got = list(read_messages(path))
    assert len(got) == len(written)
    for (k1, t1, m1), (k2, t2, m2) in zip(written, got, strict=True):
        assert (k1, t1) == (k2, t2) and m1 == m2
    # the recorded bytes are exactly the wire bytes
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        raw = [msg.data for _, _, msg in make_reader(f).iter_messages(log_time_order=True)]
    assert raw == [codec.encode(x) for _, _, x in written]


def test_node_query_reply_without_verification_fields_decodes_to_defaults() -> None:
    """A reply from a bayes service that does not know the verify stage's optional fields."""
    def drop(h: dict[str, Any]) -> None:
        for k in ("verified_seq", "verified_node_id", "verified_score"):
            h["f"].pop(k)

    full = EXAMPLES["NodeQueryReply"].model_copy(
        update={"verified_seq": 4, "verified_node_id": 3, "verified_score": 12.5}
    )
    assert codec.decode(codec.encode(full), m.NodeQueryReply) == full
    back = codec.decode(_mutated("NodeQueryReply", drop), m.NodeQueryReply)
    assert (back.verified_seq, back.verified_node_id, back.verified_score) == (-1, -1, 0.0)
    assert back.node_id == EXAMPLES["NodeQueryReply"].node_id


def test_errors_are_hiermap_errors() -> None:
    assert issubclass(DecodeError, MessageError) and issubclass(MessageError, InputError)
    assert issubclass(DecodeError, HiermapError)


# ---------------------------------------------------------------------------------------------
# corrupted payloads


def _split(data: bytes) -> tuple[dict[str, Any], bytes]:
    (hlen,) = struct.unpack_from("<I", data, 4)
    start = 8 + hlen
    start += (-start) % 8
    return json.loads(data[8 : 8 + hlen]), data[start:]


def _join(header: dict[str, Any], payload: bytes) -> bytes:
    h = json.dumps(header).encode()
    head = b"HMW1" + struct.pack("<I", len(h)) + h
    return head + b"\0" * ((-len(head)) % 8) + payload


def _mutated(name: str, mutate: Callable[[dict[str, Any]], None], payload: bytes | None = None) -> bytes:
    header, body = _split(codec.encode(EXAMPLES[name]))
    mutate(header)
    return _join(header, body if payload is None else payload)


def _set_field(key: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def f(h: dict[str, Any]) -> None:
        h["f"][key] = value

    return f


def _array(name: str, index: int, value: Any) -> Callable[[dict[str, Any]], None]:
    def f(h: dict[str, Any]) -> None:
        [entry] = [a for a in h["a"] if a[0] == name]
        entry[index] = value

    return f


def _frame_with_ranges(ranges: np.ndarray) -> bytes:
    header, body = _split(codec.encode(EXAMPLES["Frame"]))
    descr = [a for a in header["a"]]
    blobs = []
    pos = 0
    for a in descr:
        n = int(np.prod(a[2])) * np.dtype(a[1]).itemsize
        blob = body[pos : pos + n]
        pos += n + (-n) % 8
        if a[0] == "ranges_m":
            blob = ranges.astype("<f4").tobytes()
            a[2] = [len(ranges)]
        blobs.append(blob + b"\0" * ((-len(blob)) % 8))
    return _join(header, b"".join(blobs))


BAD_PAYLOADS: list[tuple[str, type[WireMessage], Callable[[], bytes], str]] = [
    ("garbage", m.Frame, lambda: b"\x00\x01garbage" * 20, "not a hiermap codec payload"),
    ("empty", m.Frame, lambda: b"", "not a hiermap codec payload"),
    ("truncated header", m.Frame, lambda: codec.encode(EXAMPLES["Frame"])[:30], "header length"),
    (
        "truncated arrays",
        m.Frame,
        lambda: codec.encode(EXAMPLES["Frame"])[:-100],
        "Frame.ranges_m|Frame.odom_delta|Frame.gt_pose",
    ),
    (
        "bad header json",
        m.Frame,
        lambda: b"HMW1" + struct.pack("<I", 5) + b"{nope" + b"\0" * 3,
        "header is not valid JSON",
    ),
    (
        "wrong schema",
        m.Frame,
        lambda: codec.encode(EXAMPLES["Label"]),
        "schema 'hiermap.Label/1' is not the expected",
    ),
    (
        "wrong version",
        m.Frame,
        lambda: _mutated("Frame", lambda h: h.update(s="hiermap.Frame/2")),
        "hiermap.Frame/2",
    ),
    (
        "wrong dtype",
        m.Frame,
        lambda: _mutated("Frame", _array("odom_delta", 1, "<f4")),
        "Frame.odom_delta: dtype <f4 is not the required float64",
    ),
    (
        "unknown dtype",
        m.Frame,
        lambda: _mutated("Frame", _array("odom_delta", 1, "<c16")),
        "Frame.odom_delta: dtype '<c16' is not the required float64",
    ),
    (
        "wrong fixed shape",
        m.Frame,
        lambda: _mutated("Frame", _array("odom_delta", 2, [2])),
        "Frame.odom_delta",
    ),
    (
        "NaN ranges",
        m.Frame,
        lambda: _frame_with_ranges(np.array([1.0, np.nan, np.nan, np.nan, 2.0])),
        r"Frame.ranges_m: 3 NaN values",
    ),
    (
        "negative ranges",
        m.Frame,
        lambda: _frame_with_ranges(np.array([1.0, -2.0])),
        "Frame.ranges_m: 1 values below",
    ),
    (
        "too many beams",
        m.Frame,
        lambda: _frame_with_ranges(np.ones(8193)),
        "Frame.ranges_m: d=8193 exceeds the cap",
    ),
    (
        "NaN stamp",
        m.Frame,
        lambda: _mutated("Frame", _set_field("stamp_s", float("nan"))),
        "Frame.stamp_s: nan",
    ),
    (
        "string seq",
        m.Frame,
        lambda: _mutated("Frame", _set_field("seq", "5")),
        "Frame.seq: expected an integer",
    ),
    ("negative seq", m.Frame, lambda: _mutated("Frame", _set_field("seq", -1)), "Frame.seq: -1 is below"),
    ("bad vehicle", m.Frame, lambda: _mutated("Frame", _set_field("vehicle", "a/b")), "Frame.vehicle: 'a/b'"),
    (
        "unknown field",
        m.Frame,
        lambda: _mutated("Frame", _set_field("colour", 1)),
        "unknown scalar field 'colour'",
    ),
    (
        "missing field",
        m.Frame,
        lambda: _mutated("Frame", lambda h: h["f"].pop("max_range_m")),
        "Frame.max_range_m: required",
    ),
    (
        "basis d mismatch",
        m.EigenModel,
        lambda: _mutated(
            "EigenModel", _array("mean", 2, [49]), payload=_split(codec.encode(EXAMPLES["EigenModel"]))[1][8:]
        ),
        r"EigenModel.basis: shape \(50, 3\) gives d=50 but mean has d=49",
    ),
    (
        "bad literal",
        m.Label,
        lambda: _mutated("Label", _set_field("shift_reason", "teleport")),
        "Label.shift_reason: 'teleport' is not one of",
    ),
    (
        "prob above 1",
        m.Belief,
        lambda: _mutated("Belief", _set_field("prob", 1.5)),
        "Belief.prob: 1.5 is above",
    ),
    (
        "bad loop kind",
        m.LoopEvent,
        lambda: _mutated("LoopEvent", _set_field("kind", "maybe")),
        "LoopEvent.kind",
    ),
    (
        "inlier ratio above 1",
        m.Verification,
        lambda: _mutated("Verification", _set_field("inlier_ratio", 1.5)),
        "Verification.inlier_ratio: 1.5 is above",
    ),
    (
        "negative rms",
        m.Verification,
        lambda: _mutated("Verification", _set_field("rms_m", -0.1)),
        "Verification.rms_m: -0.1 is below",
    ),
    (
        "NaN score",
        m.Verification,
        lambda: _mutated("Verification", _set_field("score", float("nan"))),
        "Verification.score: nan",
    ),
    (
        "matched frame without a node",
        m.Verification,
        lambda: _mutated("Verification", _set_field("node_id", -1)),
        "Verification.matched_seq: 3 but node_id is -1",
    ),
    (
        "pose not 3",
        m.Verification,
        lambda: _mutated(
            "Verification", _array("T_matched_scan", 2, [2]), payload=np.zeros(2).tobytes()
        ),
        "Verification.T_matched_scan",
    ),
    (
        "rel not n-1",
        m.SubmapConfiguration,
        lambda: codec.encode(
            m.SubmapConfiguration.model_construct(
                **{
                    **EXAMPLES["SubmapConfiguration"].__dict__,
                    "rel": np.zeros((1, 3)),
                    "rel_cov": np.zeros((1, 3, 3)),
                }
            )
        ),
        "SubmapConfiguration.rel: 1 relative transforms for 4 submaps",
    ),
    (
        "not a png",
        m.GeoImage,
        lambda: codec.encode(
            m.GeoImage.model_construct(**{**EXAMPLES["GeoImage"].__dict__, "data": b"GIF89a" + bytes(30)})
        ),
        "GeoImage.data: 36 bytes do not start",
    ),
    (
        "negative counter",
        m.Diagnostics,
        lambda: _mutated("Diagnostics", _set_field("counters", {"frames": -1})),
        r"Diagnostics.counters\['frames'\]",
    ),
]


@pytest.mark.parametrize(("case", "cls", "make", "match"), BAD_PAYLOADS, ids=[c[0] for c in BAD_PAYLOADS])
def test_bad_payload_raises_decode_error_naming_the_field(
    case: str, cls: type[WireMessage], make: Callable[[], bytes], match: str
) -> None:
    data = make()
    with pytest.raises(DecodeError, match=match):
        codec.decode(data, cls)


def test_topk_length_is_capped() -> None:
    with pytest.raises(MessageError, match="Belief.topk_node_ids: k=65 exceeds the cap of 64"):
        m.Belief(
            vehicle="ugv1",
            seq=0,
            node_id=0,
            submap_id=0,
            prob=0.5,
            p_unmapped=0.5,
            relocalized=False,
            topk_node_ids=np.arange(65),
            topk_probs=np.zeros(65),
        )
    with pytest.raises(MessageError, match="topk_probs: shape"):
        m.Belief(
            vehicle="ugv1",
            seq=0,
            node_id=0,
            submap_id=0,
            prob=0.5,
            p_unmapped=0.5,
            relocalized=False,
            topk_node_ids=np.arange(3),
            topk_probs=np.zeros(2),
        )


def test_construction_rejects_bad_values_with_message_error() -> None:
    with pytest.raises(MessageError, match="Frame.ranges_m: 2 NaN values"):
        m.Frame(
            vehicle="ugv1",
            seq=0,
            stamp_s=0.0,
            ranges_m=np.array([np.nan, np.nan, 1.0]),
            angle_min_rad=0.0,
            angle_increment_rad=0.1,
            max_range_m=5.0,
            odom_delta=np.zeros(3),
        )
    with pytest.raises(MessageError, match="Frame.seq"):
        m.Frame(
            vehicle="ugv1",
            seq="x",
            stamp_s=0.0,
            ranges_m=np.ones(3),
            angle_min_rad=0.0,
            angle_increment_rad=0.1,
            max_range_m=5.0,
            odom_delta=np.zeros(3),
        )
    with pytest.raises(MessageError, match="floating dtype"):
        m.SubmapConfiguration(
            vehicle="ugv1",
            seq=0,
            version=0,
            submap_ids=np.array([0.5]),
            poses=np.zeros((1, 3)),
            rel=np.zeros((0, 3)),
            rel_cov=np.zeros((0, 3, 3)),
            loops=np.zeros((0, 2), np.int64),
        )


def test_oversized_payload_rejected_before_parsing() -> None:
    big = b"HMW1" + b"\0" * (codec.MAX_MESSAGE_BYTES + 1)
    with pytest.raises(DecodeError, match="exceeds the cap"):
        codec.decode(big, m.Frame)


def test_decode_any_unknown_schema() -> None:
    with pytest.raises(DecodeError, match="unknown schema 'hiermap.Teleport/1'"):
        codec.decode_any(codec.encode(EXAMPLES["Frame"]), "application/octet-stream;hiermap.Teleport/1")
    with pytest.raises(DecodeError, match="does not match the encoding"):
        codec.decode_any(codec.encode(EXAMPLES["Frame"]), codec.encoding_string(m.Label))


@pytest.mark.parametrize("name", NAMES)
def test_random_corruption_never_escapes_as_another_exception(name: str) -> None:
    """Seeded byte flips / truncations: decode either raises DecodeError or returns a valid message."""
    rng = np.random.default_rng(NAMES.index(name))
    data = bytearray(codec.encode(EXAMPLES[name]))
    cls = type(EXAMPLES[name])
    for _ in range(150):
        bad = bytearray(data)
        if rng.random() < 0.3:
            bad = bad[: int(rng.integers(0, len(bad)))]
        else:
            for pos in rng.integers(0, len(bad), int(rng.integers(1, 4))):
                bad[pos] = int(rng.integers(0, 256))
        try:
            out = codec.decode(bytes(bad), cls)
        except DecodeError:
            continue
        assert isinstance(out, cls)
        codec.decode(codec.encode(out), cls)  # whatever was accepted is itself a valid message


def test_header_floats_round_trip_bit_exact() -> None:
    """Scalars travel as JSON text: every double (tiny, huge, subnormal, negative zero) comes back exact."""
    rng = np.random.default_rng(11)
    raw = np.frombuffer(rng.bytes(8 * 3000), np.float64)
    values = [v for v in raw.tolist() if np.isfinite(v)] + [5e-324, -0.0, 1.7976931348623157e308, 0.1, 1 / 3]
    base = EXAMPLES["Frame"]
    for v in values:
        msg = m.Frame.model_construct(**{**base.__dict__, "angle_min_rad": v, "stamp_s": abs(v)})
        back = codec.decode(codec.encode(msg), m.Frame)
        assert struct.pack("<d", back.angle_min_rad) == struct.pack("<d", v)
        assert struct.pack("<d", back.stamp_s) == struct.pack("<d", abs(v))


def test_wire_only_conversions() -> None:
    pts = np.array([[0.5, -1.25], [3.0, 4.0]])
    cloud = m.SubmapCloud.from_core(pts, submap_id=7, vehicle="ugv2", seq=9, version=3)
    back = codec.decode(codec.encode(cloud), m.SubmapCloud)
    assert back.to_core().dtype == np.float32 and back.to_core().tolist() == pts.tolist()
    assert (back.vehicle, back.submap_id, back.seq, back.version) == ("ugv2", 7, 9, 3)
    belief = core_examples()["Belief"]
    reply = m.NodeQueryReply.from_core(belief, vehicle="ugv3", stamp_s=4.5)
    assert (reply.vehicle, reply.seq, reply.node_id, reply.submap_id, reply.prob, reply.relocalized) == (
        "ugv3",
        belief.seq,
        belief.node_id,
        belief.submap_id,
        belief.prob,
        belief.relocalized,
    )


def test_jpeg_image_decodes_close_to_the_original() -> None:
    yy, xx = np.mgrid[0:64, 0:80]
    pixels = np.stack([xx * 3, yy * 4, (xx + yy) * 2], axis=-1).astype(np.uint8)  # smooth: JPEG-friendly
    img = core.GeoImage(pixels=pixels, origin_xy_m=np.array([1.0, 2.0]), m_per_px=0.5)
    msg = m.GeoImage.from_core(img, format="jpeg")
    assert msg.data[:3] == b"\xff\xd8\xff"
    back = codec.decode(codec.encode(msg), m.GeoImage).to_core()
    assert back.pixels.shape == pixels.shape
    assert np.abs(back.pixels.astype(int) - pixels.astype(int)).mean() < 3.0  # RGB order kept, lossy


def test_image_pixels_must_be_uint8() -> None:
    with pytest.raises(MessageError, match="GeoImage.pixels"):
        m.GeoImage.from_core(
            core.GeoImage(pixels=np.zeros((4, 4), np.float32), origin_xy_m=np.zeros(2), m_per_px=1)
        )


def test_decoded_arrays_are_read_only_views_equal_to_the_original() -> None:
    """Decode makes no copy: its arrays are read-only (a consumer cannot change a message that others
    may hold), and they carry exactly the values that were encoded (1-D and 2-D arrays)."""
    rng = np.random.default_rng(7)
    frame = m.Frame(
        vehicle="ugv1", seq=3, stamp_s=1.5, ranges_m=rng.uniform(0, 10, 181).astype(np.float32),
        angle_min_rad=-1.0, angle_increment_rad=0.01, max_range_m=10.0, odom_delta=rng.normal(size=3),
    )
    got = codec.decode(codec.encode(frame), m.Frame)
    np.testing.assert_array_equal(got.ranges_m, frame.ranges_m)
    np.testing.assert_array_equal(got.odom_delta, frame.odom_delta)
    for arr in (got.ranges_m, got.odom_delta):
        assert not arr.flags.writeable
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 1.0
    basis = rng.normal(size=(181, 4))
    model = m.EigenModel.from_core(
        core.EigenModel(
            version=1, seq=3, mean=rng.normal(size=181), basis=basis, submap_ids=np.arange(2),
            submap_means=rng.normal(size=(2, 4)), submap_spreads=np.ones(2), submap_counts=np.full(2, 5),
            eigenvalues=np.sort(rng.uniform(0, 1, 4))[::-1],
        ),
        vehicle="ugv1",
    )
    back = codec.decode(codec.encode(model), m.EigenModel)
    assert back.basis.shape == (181, 4) and not back.basis.flags.writeable
    np.testing.assert_array_equal(back.basis, basis)
