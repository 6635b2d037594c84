"""Smoke tests of `hiermap info` (text and --json) and `hiermap bench codec`, run as real processes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hiermap import types as core
from schemas.recording import RecordingWriter


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "services.cli", *args], capture_output=True, text=True, timeout=120
    )


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "synthetic.mcap"
    rng = np.random.default_rng(3)
    with RecordingWriter(path, metadata={"source": "synthetic test frames"}) as rec:
        for i in range(25):
            rec.write_frame(
                core.Frame(
                    seq=i,
                    stamp_s=2.0 + 0.5 * i,
                    ranges_m=rng.random(181).astype(np.float32) * 9,
                    angle_min_rad=-np.pi / 2,
                    angle_increment_rad=np.pi / 180,
                    max_range_m=9.0,
                    odom_delta=np.array([0.2, 0.0, 0.01]),
                    gt_pose=np.array([0.2 * i, 0.0, 0.0]),
                )
            )
        rec.write_image(
            core.GeoImage(pixels=np.zeros((8, 8), np.uint8), origin_xy_m=np.zeros(2), m_per_px=1.0),
            stamp_s=2.0,
        )
    return path


def test_info_json(recording: Path) -> None:
    out = _cli("info", str(recording), "--json")
    assert out.returncode == 0, out.stderr
    info = json.loads(out.stdout)
    assert (info["frames"], info["beams"], info["has_ground_truth"], info["has_image"]) == (
        25,
        181,
        True,
        True,
    )
    assert info["duration_s"] == pytest.approx(12.0)
    assert info["channels"]["hiermap/ugv1/frame"]["count"] == 25
    assert info["metadata"]["hiermap"]["source"] == "synthetic test frames"


def test_info_text(recording: Path) -> None:
    out = _cli("info", str(recording))
    assert out.returncode == 0, out.stderr
    for needle in (
        "hiermap/ugv1/frame",
        "hiermap.Frame/1",
        "foxglove.LaserScan",
        "/ugv1/scan",
        "181",
        "ground truth",
        "synthetic test frames",
    ):
        assert needle in out.stdout, needle


def test_info_on_a_damaged_file_is_one_line_exit_2(tmp_path: Path, recording: Path) -> None:
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(recording.read_bytes()[:500])
    out = _cli("info", str(bad))
    assert out.returncode == 2
    assert out.stderr.startswith("error: ") and "cut.mcap" in out.stderr and "Traceback" not in out.stderr
    missing = _cli("info", str(tmp_path / "absent.mcap"))
    assert missing.returncode == 2 and "no such recording" in missing.stderr


def test_bench_codec_prints_table_with_ratios() -> None:
    out = _cli(
        "bench", "codec", "--number", "20", "--repeat", "1", "--beams", "361", "--cold", "3", "--gap-ms", "1"
    )
    assert out.returncode == 0, out.stderr
    assert "hiermap-codec/1" in out.stdout and "pydantic JSON" in out.stdout and "ratio" in out.stdout
    assert "cold caches" in out.stdout and "cold / hot" in out.stdout


def test_recover_command(tmp_path: Path, recording: Path) -> None:
    data = recording.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:-30])  # lose the footer: unreadable, but every chunk is intact
    out = _cli("recover", str(cut), "-o", str(tmp_path / "fixed.mcap"), "--json")
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["truncated"] and result["messages_kept"] > 0
    info = json.loads(_cli("info", str(tmp_path / "fixed.mcap"), "--json").stdout)
    assert info["frames"] == 25 and info["has_image"]
