"""MCAP recordings: frames, images and typed messages round-trip bit-exact; bad files fail clearly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hiermap import types as core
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
