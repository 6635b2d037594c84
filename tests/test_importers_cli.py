"""`hiermap import carmen`: smoke test through the real CLI, the MCAP it writes, and its errors."""

from __future__ import annotations

import gzip
import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hiermap.importers import read_carmen
from schemas.recording import read_frames, read_metadata, recording_info

RADISH = Path("/work/shared/datasets/radish_corrected_carmen")
ACES = RADISH / "aces-corrected.log.gz"
needs_radish = pytest.mark.skipif(not ACES.is_file(), reason=f"Radish logs not found in {RADISH}")


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", *args], capture_output=True, text=True,
                          timeout=120)


@needs_radish
def test_import_aces_writes_every_frame_with_metadata(tmp_path: Path) -> None:
    out = tmp_path / "aces.mcap"
    run = _cli("import", "carmen", str(ACES), "-o", str(out), "--vehicle", "ugv7")
    assert run.returncode == 0, run.stderr
    n_lines = gzip.decompress(ACES.read_bytes()).decode("latin-1").count("\nFLASER ")
    assert f"{n_lines} frames x 180 beams" in run.stdout and "ground truth: yes" in run.stdout
    info = recording_info(out)
    assert info["frames"] == n_lines and info["beams"] == 180 and info["has_ground_truth"]
    assert info["vehicles"] == ["ugv7"]
    meta = read_metadata(out)["hiermap"]
    assert meta["source_sha256"] == hashlib.sha256(ACES.read_bytes()).hexdigest()
    assert meta["source_file"] == ACES.name and "Patrick Beeson" in meta["attribution"]
    assert json.loads(meta["importer_options"])["synth_odometry"] is False
    # the recording holds exactly what the importer read
    direct = read_carmen(ACES).frames
    recorded = list(read_frames(out))
    assert len(recorded) == len(direct)
    for a, b in zip(direct, recorded, strict=True):
        assert a.seq == b.seq and a.stamp_s == b.stamp_s
        np.testing.assert_array_equal(a.ranges_m, b.ranges_m)
        np.testing.assert_array_equal(a.odom_delta, b.odom_delta)
        np.testing.assert_array_equal(a.gt_pose, b.gt_pose)


@needs_radish
def test_import_is_byte_identical_when_repeated(tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    for out in (a, b):
        run = _cli("import", "carmen", str(RADISH / "orebro-corrected.log.gz"), "-o", str(out),
                   "--synth-odometry", "--seed", "5", "--limit", "120")
        assert run.returncode == 0, run.stderr
    assert a.read_bytes() == b.read_bytes()
    assert recording_info(a)["frames"] == 120


def test_bad_line_is_one_error_line_and_skip_bad_counts(tmp_path: Path) -> None:
    log = tmp_path / "bad.log"
    good = "FLASER 3 1 2 3 0 0 0 0 0 0 {t} h {t}\nODOM 0.5 0 0 0 0 0 {t} h {t}\n"
    log.write_text(good.format(t=1) + "FLASER 3 1 2\n" + good.format(t=2) + good.format(t=3))
    run = _cli("import", "carmen", str(log), "-o", str(tmp_path / "x.mcap"))
    assert run.returncode == 2
    assert f"{log}:3:" in run.stderr and "--skip-bad" in run.stderr and "Traceback" not in run.stderr
    run = _cli("import", "carmen", str(log), "-o", str(tmp_path / "x.mcap"), "--skip-bad")
    assert run.returncode == 0, run.stderr
    assert "3 frames x 3 beams" in run.stdout and "1 bad lines skipped" in run.stdout
    assert "ground truth: no" in run.stdout


def test_help_teaches_with_an_example() -> None:
    run = _cli("import", "carmen", "--help")
    assert run.returncode == 0 and "--synth-odometry" in run.stdout and "Example" in run.stdout
