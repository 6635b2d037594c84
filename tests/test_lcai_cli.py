"""Smoke tests of `hiermap eval-lcai` and `hiermap bench lcai --help` on a tiny synthetic recording."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hiermap.lcai.synthetic import SyntheticWorldConfig, make_world


@pytest.fixture(scope="module")
def tiny_recording(tmp_path_factory) -> Path:
    from schemas.recording import RecordingWriter

    w = make_world(SyntheticWorldConfig(blocks=(2, 2), step_m=0.8, seed=2))
    path = tmp_path_factory.mktemp("lcai") / "tiny.mcap"
    with RecordingWriter(path, foxglove=False) as rec:
        for f in w.frames:
            rec.write_frame(f)
        rec.write_image(w.image)
    return path


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "services.cli", *args], capture_output=True, text=True, timeout=600
    )


def test_eval_lcai_smoke(tiny_recording: Path, tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    res = _cli(
        "eval-lcai",
        str(tiny_recording),
        "--json",
        str(out),
        "--plots",
        str(tmp_path / "plots"),
        "--min-submap-m",
        "12",
        "--population",
        "40",
        "--generations",
        "30",
    )
    assert res.returncode == 0, res.stderr
    data = json.loads(out.read_text())
    for key in ("odometry", "mapping_only", "kummerle", "appearance_only", "lcai_ga", "lcai"):
        assert data["methods"][key]["rms_m"] >= 0 and "seconds" in data["methods"][key]
    assert data["methods"]["lcai"]["rms_m"] < data["methods"]["odometry"]["rms_m"]
    assert (tmp_path / "plots" / "lcai_configurations.png").stat().st_size > 0
    assert "lcai" in res.stdout


def test_eval_lcai_bad_input_is_one_line_error(tmp_path: Path) -> None:
    bad = tmp_path / "not.mcap"
    bad.write_bytes(b"garbage")
    res = _cli("eval-lcai", str(bad))
    assert res.returncode == 2
    assert res.stderr.startswith("error:") and "Traceback" not in res.stderr
    res = _cli("eval-lcai", str(bad), "--loops", "sometimes")
    assert res.returncode == 2 and "--loops" in res.stderr
    res = _cli("eval-lcai", str(bad), "--edge-method", "sobel")
    assert res.returncode == 2 and "--edge-method" in res.stderr
    res = _cli("eval-lcai", str(bad), "--structure-gray", "90")
    assert res.returncode == 2 and "--structure-gray" in res.stderr


def test_eval_lcai_road_term_on_without_a_legend_is_one_line_error(tiny_recording: Path) -> None:
    res = _cli("eval-lcai", str(tiny_recording), "--min-submap-m", "12", "--road-term", "on")
    assert res.returncode == 2 and "road_gray" in res.stderr and "Traceback" not in res.stderr


def test_bench_lcai_help_and_bad_sizes() -> None:
    res = _cli("bench", "lcai", "--help")
    assert res.returncode == 0 and "GVF" in res.stdout
    res = _cli("bench", "lcai", "--sizes", "abc")
    assert res.returncode == 2 and "--sizes" in res.stderr


def test_eval_lcai_without_image_says_how_to_render_one(tmp_path: Path) -> None:
    from schemas.recording import RecordingWriter

    w = make_world(SyntheticWorldConfig(blocks=(2, 2), step_m=0.8, seed=2))
    path = tmp_path / "noimage.mcap"
    with RecordingWriter(path, foxglove=False) as rec:
        for f in w.frames[:60]:
            rec.write_frame(f)
    res = _cli("eval-lcai", str(path), "--min-submap-m", "12")
    assert res.returncode == 2 and "--render-m-per-px" in res.stderr


def test_eval_lcai_takes_loops_from_confirmed_loop_events(tmp_path: Path) -> None:
    from hiermap.segmentation import SegmentationConfig, Segmenter
    from hiermap.types import LoopEvent
    from schemas.messages import LoopEvent as LoopEventMsg
    from schemas.recording import RecordingWriter

    w = make_world(SyntheticWorldConfig(blocks=(2, 2), step_m=0.8, seed=2))
    frames = w.frames[:330]
    seg = Segmenter(SegmentationConfig(min_submap_m=12.0))
    labels = [seg.step(f) for f in frames]
    last = labels[-1]
    ev = LoopEvent(
        seq=last.seq,
        kind="confirmed",
        query_node=last.node_id,
        matched_node=0,
        matched_submap=0,
        confidence=0.9,
    )
    path = tmp_path / "events.mcap"
    with RecordingWriter(path, foxglove=False) as rec:
        for f in frames:
            rec.write_frame(f)
        rec.write_image(w.image)
        rec.write_message("hiermap/ugv1/loop", LoopEventMsg.from_core(ev, vehicle="ugv1"), frames[-1].stamp_s)
    out = tmp_path / "e.json"
    res = _cli(
        "eval-lcai",
        str(path),
        "--loops",
        "events",
        "--json",
        str(out),
        "--min-submap-m",
        "12",
        "--population",
        "30",
        "--generations",
        "10",
    )
    assert res.returncode == 0, res.stderr
    data = json.loads(out.read_text())
    assert data["loop_source"] == "events"
    assert data["loops_requested"] == [[0, last.submap_id]]
    assert data["n_loops"] <= 1  # kept only if the two clouds overlap
