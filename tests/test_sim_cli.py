"""`hiermap sim` end to end: real MCAP files, byte-identical per seed, several vehicles, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from schemas.recording import read_frames, read_images, read_metadata

MONACO = Path("/work/shared/datasets/osm_roadmap_fixtures/monaco.osm.gz")


def _sim(*args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "services.cli", "sim", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def small_config(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("simcfg") / "small.json"
    p.write_text(json.dumps({"world_size_m": 250.0, "junction_spacing_m": 70.0}))
    return p


def test_same_seed_gives_byte_identical_recordings(tmp_path: Path, small_config: Path) -> None:
    outs = []
    for name, seed in (("a", "4"), ("b", "4"), ("c", "5")):
        out = tmp_path / f"{name}.mcap"
        res = _sim("-o", str(out), "--seed", seed, "--frames", "80", "--config", str(small_config),
                   "--image-blur", "1.5", "--image-noise", "4", "--image-offset-m", "2,-1")
        assert res.returncode == 0, res.stderr
        outs.append(out.read_bytes())
    assert outs[0] == outs[1]
    assert outs[0] != outs[2]
    frames = list(read_frames(tmp_path / "a.mcap"))
    assert len(frames) == 80 and frames[10].gt_pose is not None and frames[10].n_beams == 361
    meta = read_metadata(tmp_path / "a.mcap")["hiermap"]
    assert meta["world"] == "jungle" and meta["seed"] == "4"
    cfg = json.loads(meta["config_json"])
    assert cfg["image"]["blur_px"] == 1.5 and cfg["world_size_m"] == 250.0 and cfg["n_frames"] == 80
    (img,) = read_images(tmp_path / "a.mcap")
    assert img.pixels.ndim == 3
    true_origin = np.array([float(v) for v in meta["image_true_origin_xy_m"].split(",")])
    np.testing.assert_allclose(img.origin_xy_m - true_origin, [2.0, -1.0], atol=1e-6)


def test_two_vehicles_in_one_recording(tmp_path: Path, small_config: Path) -> None:
    out = tmp_path / "fleet.mcap"
    res = _sim("-o", str(out), "--vehicles", "2", "--length-m", "120", "--config", str(small_config),
               "--no-foxglove")
    assert res.returncode == 0, res.stderr
    meta = read_metadata(out)["hiermap"]
    assert meta["vehicles"] == "ugv1,ugv2" and "ugv2.n_frames" in meta
    f1, f2 = list(read_frames(out, vehicle="ugv1")), list(read_frames(out, vehicle="ugv2"))
    assert len(f1) == int(meta["n_frames"]) and len(f2) == int(meta["ugv2.n_frames"])
    assert not np.allclose(f1[0].gt_pose, f2[0].gt_pose)
    assert len(read_images(out)) == 1


@pytest.mark.skipif(not MONACO.is_file(), reason="Monaco OSM fixture not available")
def test_osm_world_recording_carries_the_attribution(tmp_path: Path) -> None:
    out = tmp_path / "monaco.mcap"
    res = _sim("-o", str(out), "--osm", str(MONACO), "--frames", "50", "--no-foxglove")
    assert res.returncode == 0, res.stderr
    meta = read_metadata(out)["hiermap"]
    assert meta["world"] == "osm" and "© OpenStreetMap contributors" in meta["attribution"]
    assert len(list(read_frames(out))) == 50


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--frames", "10", "--length-m", "100"], "--frames and --length-m"),
        (["--world", "osm"], "--world osm needs --osm"),
        (["--image-offset-m", "3"], "--image-offset-m"),
        (["--image-m-per-px", "-1"], "image.m_per_px=-1.0"),
        (["--image-m-per-px", "0.06"], "raise m_per_px"),
        (["--config", "/nonexistent/cfg.json"], "--config"),
        (["--osm", "/nonexistent/x.osm.gz"], "does not exist"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, args: list[str], message: str) -> None:
    res = _sim("-o", str(tmp_path / "x.mcap"), *args)
    assert res.returncode == 2, (res.stdout, res.stderr)
    assert message in res.stderr and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_help_teaches_with_examples() -> None:
    res = _sim("--help")
    assert res.returncode == 0 and "hiermap sim -o jungle.mcap" in res.stdout


def test_bench_sim_prints_a_table() -> None:
    cmd = [sys.executable, "-m", "services.cli", "bench", "sim", "--frames", "30"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "laser scans" in res.stdout and "scans/s" in res.stdout
