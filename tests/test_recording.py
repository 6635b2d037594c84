"""MCAP recordings: frames, images and typed messages round-trip bit-exact; bad files fail clearly."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from hiermap import types as core
from hiermap.errors import InputError
from schemas.errors import RecordingError
from schemas.recording import (
    RecordingWriter,
    read_frames,
    read_images,
    read_messages,
    read_metadata,
    recording_info,
)


def synthetic_frames(n: int, *, beams: int = 361, gt: bool = True, seed: int = 0) -> list[core.Frame]:
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(n):
        ranges = (rng.random(beams) * 20).astype(np.float32)
        ranges[rng.integers(0, beams, 3)] = np.inf  # no-return beams are legal
        frames.append(
            core.Frame(
                seq=i,
                stamp_s=100.0 + i / 7.0,
                ranges_m=ranges,
                angle_min_rad=-np.pi / 2,
                angle_increment_rad=np.pi / (beams - 1),
                max_range_m=20.0,
                odom_delta=np.zeros(3) if i == 0 else rng.normal(0, [0.1, 0.01, 0.02]),
                gt_pose=rng.normal(size=3) if gt else None,
            )
        )
    return frames


def assert_frames_equal(a: core.Frame, b: core.Frame) -> None:
    assert (a.seq, a.stamp_s, a.angle_min_rad, a.angle_increment_rad, a.max_range_m) == (
        b.seq,
        b.stamp_s,
        b.angle_min_rad,
        b.angle_increment_rad,
        b.max_range_m,
    )
    assert a.ranges_m.dtype == b.ranges_m.dtype == np.float32
    assert a.ranges_m.tobytes() == b.ranges_m.tobytes()
    assert np.asarray(a.odom_delta, np.float64).tobytes() == b.odom_delta.tobytes()
    assert (a.gt_pose is None) == (b.gt_pose is None)
    if a.gt_pose is not None:
        assert np.asarray(a.gt_pose, np.float64).tobytes() == b.gt_pose.tobytes()


def test_frames_round_trip_bit_exact_in_seq_order(tmp_path: Path) -> None:
    frames = synthetic_frames(40)
    path = tmp_path / "run.mcap"
    with RecordingWriter(path, metadata={"source": "synthetic", "attribution": "test"}) as rec:
        for f in reversed(frames):  # written out of order: readers still give seq order
            rec.write_frame(f)
    back = list(read_frames(path))
    assert [f.seq for f in back] == list(range(40))
    for a, b in zip(frames, back, strict=True):
        assert_frames_equal(a, b)
    meta = read_metadata(path)["hiermap"]
    assert meta["source"] == "synthetic" and meta["vehicle"] == "ugv1"


def test_foxglove_channels_and_info(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    rng = np.random.default_rng(1)
    image = core.GeoImage(
        pixels=rng.integers(0, 256, (12, 17, 3), dtype=np.uint8),
        origin_xy_m=np.array([3.5, -2.0]),
        m_per_px=0.25,
        rotation_rad=0.1,
        source="sat",
    )
    with RecordingWriter(path) as rec:
        for f in synthetic_frames(10):
            rec.write_frame(f)
        rec.write_image(image, uav="uav1", stamp_s=100.0)
    info = recording_info(path)
    assert info["frames"] == 10 and info["beams"] == 361
    assert info["has_ground_truth"] and info["has_image"] and info["vehicles"] == ["ugv1"]
    ch = info["channels"]
    assert ch["/ugv1/scan"] == {"count": 10, "schema": "foxglove.LaserScan", "encoding": "json"}
    assert ch["/ugv1/gt"]["count"] == 10 and ch["/ugv1/odom"]["schema"] == "foxglove.PoseInFrame"
    assert ch["/uav/uav1/image"]["schema"] == "foxglove.CompressedImage"
    assert ch["hiermap/ugv1/frame"] == {
        "count": 10,
        "schema": "hiermap.Frame/1",
        "encoding": "hiermap-codec/1",
    }
    assert info["duration_s"] == pytest.approx(9 / 7.0)
    [img] = read_images(path)
    assert img.pixels.tobytes() == image.pixels.tobytes() and img.pixels.shape == (12, 17, 3)
    assert img.origin_xy_m.tolist() == [3.5, -2.0] and img.m_per_px == 0.25 and img.source == "sat"


def test_foxglove_scans_can_be_decimated_while_poses_stay_dense(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with RecordingWriter(path, foxglove_scan_every=4) as rec:
        for f in synthetic_frames(10):
            rec.write_frame(f)
    ch = recording_info(path)["channels"]
    assert ch["/ugv1/scan"]["count"] == 3  # frames 0, 4, 8
    assert ch["/ugv1/odom"]["count"] == 10 and ch["hiermap/ugv1/frame"]["count"] == 10
    with pytest.raises(InputError, match="foxglove_scan_every"):
        RecordingWriter(tmp_path / "bad.mcap", foxglove_scan_every=0)


def test_no_ground_truth_and_no_foxglove(tmp_path: Path) -> None:
    path = tmp_path / "plain.mcap"
    with RecordingWriter(path, foxglove=False, vehicle="ugv2") as rec:
        for f in synthetic_frames(5, gt=False, beams=180):
            rec.write_frame(f)
    info = recording_info(path)
    assert (info["frames"], info["beams"], info["has_ground_truth"], info["has_image"]) == (
        5,
        180,
        False,
        False,
    )
    assert list(info["channels"]) == ["hiermap/ugv2/frame"]
    assert [f.seq for f in read_frames(path, vehicle="ugv2")] == list(range(5))
    with pytest.raises(RecordingError, match="no frames of vehicle 'ugv1'"):
        list(read_frames(path, vehicle="ugv1"))


def test_read_messages_filters_by_key_pattern(tmp_path: Path) -> None:
    path = tmp_path / "two.mcap"
    with RecordingWriter(path, foxglove=False) as rec:
        for f in synthetic_frames(3):
            rec.write_frame(f)
            rec.write_frame(f, vehicle="ugv2")
    assert recording_info(path)["frames_by_vehicle"] == {"ugv1": 3, "ugv2": 3}
    got = list(read_messages(path, keys=["hiermap/ugv2/*"]))
    assert [(k, m.vehicle, m.seq) for k, _, m in got] == [("hiermap/ugv2/frame", "ugv2", i) for i in range(3)]
    assert got[1][1] == pytest.approx(100.0 + 1 / 7.0)
    with pytest.raises(RecordingError, match="several vehicles"):
        list(read_frames(path))


@pytest.fixture()
def good_file(tmp_path: Path) -> bytes:
    path = tmp_path / "good.mcap"
    with RecordingWriter(path) as rec:
        for f in synthetic_frames(30):
            rec.write_frame(f)
    return path.read_bytes()


@pytest.mark.parametrize("damage", ["half", "no_footer", "garbage", "flipped_byte", "empty"])
def test_damaged_recordings_raise_recording_error(tmp_path: Path, good_file: bytes, damage: str) -> None:
    data = {
        "half": good_file[: len(good_file) // 2],
        "no_footer": good_file[:-20],
        "garbage": b"definitely not an mcap file" * 50,
        "flipped_byte": good_file[:3000] + bytes([good_file[3000] ^ 0xFF]) + good_file[3001:],
        "empty": b"",
    }[damage]
    path = tmp_path / "bad.mcap"
    path.write_bytes(data)
    for reader in (lambda: list(read_frames(path)), lambda: recording_info(path)):
        with pytest.raises(RecordingError, match="bad.mcap"):
            reader()


def test_missing_file_raises_recording_error(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="no such recording"):
        list(read_frames(tmp_path / "nope.mcap"))


def _strict_json(data: bytes) -> object:
    def reject(constant: str) -> object:
        raise ValueError(f"non-JSON constant {constant}")

    return json.loads(data, parse_constant=reject)


def test_foxglove_payloads_are_strict_json_and_dead_reckoning_is_composed(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    path = tmp_path / "square.mcap"
    ranges = np.array([1.0, np.inf, 2.0], np.float32)
    with RecordingWriter(path) as rec:
        for i in range(5):  # first frame zero delta, then 4 x (forward 1 m, turn left 90 deg): a square
            delta = np.zeros(3) if i == 0 else np.array([1.0, 0.0, np.pi / 2])
            rec.write_frame(
                core.Frame(
                    seq=i,
                    stamp_s=float(i),
                    ranges_m=ranges,
                    angle_min_rad=-0.1,
                    angle_increment_rad=0.1,
                    max_range_m=5.0,
                    odom_delta=delta,
                    gt_pose=np.array([10.0, 20.0, 0.0]),
                )
            )
        rec.write_foxglove(
            "/ugv1/graph",
            "foxglove.SceneUpdate",
            {
                "deletions": [],
                "entities": [
                    {
                        "timestamp": {"sec": 1, "nsec": 0},
                        "frame_id": "world",
                        "id": "node-1",
                        "spheres": [
                            {
                                "pose": {"position": {"x": np.float64(1.0), "y": 0.0, "z": 0.0}},
                                "size": {"x": 0.3, "y": 0.3, "z": 0.3},
                                "color": {"r": 1, "g": 0, "b": 0, "a": 1},
                            }
                        ],
                    }
                ],
            },
            stamp_s=1.0,
        )
    with open(path, "rb") as f:
        reader = make_reader(f)
        by_topic: dict[str, list[dict]] = {}
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding == "json":
                assert (
                    schema is not None
                    and schema.name.startswith("foxglove.")
                    and schema.encoding == "jsonschema"
                )
                by_topic.setdefault(channel.topic, []).append(_strict_json(message.data))
    scans, odom = by_topic["/ugv1/scan"], by_topic["/ugv1/odom"]
    assert scans[0]["ranges"] == [1.0, 0.0, 2.0]  # +inf is not JSON: drawn as 0
    assert scans[0]["start_angle"] == -0.1 and scans[0]["end_angle"] == pytest.approx(0.1)
    assert scans[3]["timestamp"] == {"sec": 3, "nsec": 0}
    corners = [(p["pose"]["position"]["x"], p["pose"]["position"]["y"]) for p in odom]
    expected = [(10, 20), (11, 20), (11, 21), (10, 21), (10, 20)]  # starts at the first ground-truth pose
    assert np.allclose(corners, expected, atol=1e-9)
    q = odom[1]["pose"]["orientation"]
    assert (q["z"], q["w"]) == pytest.approx((np.sin(np.pi / 4), np.cos(np.pi / 4)))
    assert by_topic["/ugv1/gt"][0]["pose"]["position"] == {"x": 10.0, "y": 20.0, "z": 0.0}
    assert by_topic["/ugv1/graph"][0]["entities"][0]["id"] == "node-1"


def test_writer_rejects_bad_calls(tmp_path: Path) -> None:
    from schemas.messages import Belief

    f = synthetic_frames(1)[0]
    with RecordingWriter(tmp_path / "w.mcap") as rec:
        with pytest.raises(InputError, match="stamp_s"):
            rec.write_frame(dataclasses.replace(f, stamp_s=-1.0))
        with pytest.raises(InputError, match="carries hiermap.Frame/1, not hiermap.Belief/1"):
            rec.write_message(
                "hiermap/ugv1/frame", Belief.from_core(core.Belief(0, 0, 0, 1.0, 0.0, False)), 0.0
            )
        with pytest.raises(InputError, match="not a supported Foxglove type"):
            rec.write_foxglove("/x", "foxglove.Teapot", {}, 0.0)
        with pytest.raises(InputError, match="not JSON"):
            rec.write_foxglove("/x", "foxglove.PoseInFrame", {"pose": float("nan")}, 0.0)
        with pytest.raises(InputError, match="Frame.ranges_m: 1 NaN"):
            rec.write_frame(dataclasses.replace(f, ranges_m=np.array([np.nan, 1.0], np.float32)))
        rec.write_frame(f)
    with pytest.raises(InputError, match="closed"):
        rec.write_frame(f)
    with pytest.raises(InputError, match="metadata"):
        RecordingWriter(tmp_path / "m.mcap", metadata={"config": {"a": 1}})  # type: ignore[dict-item]
    with pytest.raises(InputError, match="vehicle"):
        RecordingWriter(tmp_path / "v.mcap", vehicle="bad name")
    assert [x.seq for x in read_frames(tmp_path / "w.mcap")] == [0]  # rejected calls left no trace


def test_duplicate_seq_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "dup.mcap"
    f = synthetic_frames(1)[0]
    with RecordingWriter(path, foxglove=False) as rec:
        rec.write_frame(f)
        rec.write_frame(f)
    with pytest.raises(RecordingError, match="two frames with seq 0"):
        list(read_frames(path))


def test_random_corruption_gives_recording_error_or_the_exact_frames(
    tmp_path: Path, good_file: bytes
) -> None:
    """Seeded byte flips anywhere in a file: a reader either raises RecordingError or (when the flip
    hit bytes no reader uses, e.g. statistics) returns exactly the original frames."""
    expected = synthetic_frames(30)
    rng = np.random.default_rng(5)
    path = tmp_path / "flipped.mcap"
    errors = 0
    for _ in range(60):
        bad = bytearray(good_file)
        for pos in rng.integers(0, len(bad), int(rng.integers(1, 4))):
            bad[pos] ^= int(rng.integers(1, 256))
        path.write_bytes(bytes(bad))
        try:
            got = list(read_frames(path))
        except RecordingError:
            errors += 1
            continue
        assert len(got) == len(expected)
        for a, b in zip(expected, got, strict=True):
            assert_frames_equal(a, b)
    assert errors > 40  # most flips land in CRC-checked chunk data


def test_writer_is_safe_across_threads(tmp_path: Path) -> None:
    """A recorder writes from several subscriber threads: every message lands, the file is valid."""
    import threading

    path = tmp_path / "threads.mcap"
    frames = synthetic_frames(40, beams=90)
    with RecordingWriter(path) as rec:
        threads = [
            threading.Thread(target=lambda v=v: [rec.write_frame(f, vehicle=v) for f in frames])
            for v in ("ugv1", "ugv2", "ugv3")
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=60)
    info = recording_info(path)
    assert info["frames_by_vehicle"] == {"ugv1": 40, "ugv2": 40, "ugv3": 40}
    for v in ("ugv1", "ugv2", "ugv3"):
        assert [f.seq for f in read_frames(path, vehicle=v)] == list(range(40))
