"""CARMEN importer: real Radish logs, hand-computed odometry increments, bad input, synthesized odometry."""

from __future__ import annotations

import gzip
import math
from pathlib import Path

import numpy as np
import pytest

from hiermap.errors import ConfigError, InputError
from hiermap.importers import CarmenFormatError, OdomNoise, read_carmen
from hiermap.se2 import dead_reckon

RADISH = Path("/work/shared/datasets/radish_corrected_carmen")
LOGS = sorted(RADISH.glob("*-corrected.log.gz"))
NO_RAW_ODOMETRY = {"orebro-corrected.log.gz"}  # SOURCES.md: its ODOM increments are unusable

needs_radish = pytest.mark.skipif(not LOGS, reason=f"Radish logs not found in {RADISH}")


def _count_laser_lines(path: Path) -> tuple[int, set[int]]:
    """Independent count: lines starting with FLASER, and the beam counts they declare."""
    n, beams = 0, set()
    with gzip.open(path, "rt", encoding="latin-1") as f:
        for line in f:
            if line.startswith("FLASER "):
                n += 1
                beams.add(int(line.split()[1]))
    return n, beams


@needs_radish
@pytest.mark.parametrize("path", LOGS, ids=lambda p: p.name.split("-corrected")[0])
def test_every_radish_log_gives_one_frame_per_laser_line(path: Path) -> None:
    n_lines, beams = _count_laser_lines(path)
    imported = read_carmen(path, synth_odometry=path.name in NO_RAW_ODOMETRY)
    assert len(imported.frames) == n_lines == imported.laser_lines
    assert {f.n_beams for f in imported.frames} == beams
    assert [f.seq for f in imported.frames] == list(range(n_lines))
    stamps = np.array([f.stamp_s for f in imported.frames])
    assert np.all(np.diff(stamps) > 0), "stamps must increase strictly"
    assert imported.layout == "radish-corrected" and imported.has_ground_truth
    assert np.all(imported.frames[0].odom_delta == 0.0)


# Lines 2372–2399 of aces-corrected.log.gz, verbatim except that each FLASER keeps only its first
# 4 of 180 ranges (the odometry does not depend on them).
ACES_EXCERPT = """\
FLASER 4 13.41 14.76 3.36 3.34 21.8465 -38.3894 2.97512 21.8465 -38.3894 2.97512 341.072 pippo 341.072
ODOM 21.8465 -38.3894 2.97512 0 0 0 0 pippo 0
NEFF 26.5614
ODOM 21.798 -38.38 2.90114 0 0 0 341.44 pippo 341.44
ODOM 21.5324 -38.2856 2.72122 0 0 0 341.67 pippo 341.67
ODOM 21.3529 -38.2045 2.72228 0 0 0 341.871 pippo 341.871
ODOM 21.2021 -38.141 2.77377 0 0 0 342.19 pippo 342.19
ODOM 21.0295 -38.0896 2.94675 0 0 0 342.43 pippo 342.43
ODOM 20.8242 -38.0811 -3.08085 0 0 0 342.831 pippo 342.831
FLASER 4 1.74 1.76 1.81 1.91 20.6834 -37.833 -3.13038 20.6834 -37.833 -3.13038 342.831 pippo 342.831
ODOM 20.6834 -37.833 -3.13038 0 0 0 0 pippo 0
NEFF 26.8815
ODOM 20.4259 -37.8597 -2.9658 0 0 0 343.07 pippo 343.07
ODOM 20.2218 -37.9044 -2.88888 0 0 0 343.39 pippo 343.39
ODOM 20.0038 -37.9706 -2.80291 0 0 0 343.55 pippo 343.55
ODOM 19.9109 -38.0068 -2.74049 0 0 0 343.83 pippo 343.83
ODOM 19.7644 -38.0779 -2.64213 0 0 0 344.03 pippo 344.03
ODOM 19.6367 -38.1538 -2.58496 0 0 0 344.27 pippo 344.27
FLASER 4 1.56 1.61 1.61 1.61 19.7433 -38.1041 -2.70058 19.7433 -38.1041 -2.70058 344.27 pippo 344.27
"""


def test_increments_match_hand_computation_from_raw_odom_lines(tmp_path: Path) -> None:
    # Scan 1: reset ODOM after scan 0 A = (21.8465, -38.3894, 2.97512), last ODOM before scan 1
    # B = (20.8242, -38.0811, -3.08085). World step (-1.0223, 0.3083). With cos(2.97512) = -0.986175
    # and sin(2.97512) = 0.165705 (π - 2.97512 = 0.166473, Taylor series):
    #   dx = c·(-1.0223) + s·0.3083 = 1.008167 + 0.051087 = 1.059254
    #   dy = -s·(-1.0223) + c·0.3083 = 0.169400 - 0.304038 = -0.134638
    #   dθ = wrap(-3.08085 - 2.97512) = -6.05597 + 2π = 0.227215
    # Scan 2: A = (20.6834, -37.833, -3.13038), B = (19.6367, -38.1538, -2.58496), world step
    # (-1.0467, -0.3208); cos(-3.13038) = -0.999937, sin(-3.13038) = -0.011213:
    #   dx = 1.046634 + 0.003597 = 1.050231;  dy = -0.011736 + 0.320780 = 0.309044
    #   dθ = -2.58496 + 3.13038 = 0.54542
    log_path = tmp_path / "aces_excerpt.log"
    log_path.write_text(ACES_EXCERPT)
    frames = read_carmen(log_path).frames
    assert len(frames) == 3
    np.testing.assert_allclose(frames[0].odom_delta, [0.0, 0.0, 0.0])
    np.testing.assert_allclose(frames[1].odom_delta, [1.059254, -0.134638, 0.227215], atol=2e-6)
    np.testing.assert_allclose(frames[2].odom_delta, [1.050231, 0.309044, 0.54542], atol=2e-6)
    # the corrected FLASER pose is the reference, not the odometry
    np.testing.assert_allclose(frames[1].gt_pose, [20.6834, -37.833, -3.13038])
    assert frames[0].angle_min_rad == pytest.approx(-math.pi / 2)
    assert frames[0].angle_increment_rad == pytest.approx(math.pi / 3)  # CARMEN guess: 180°/(n-1)
    assert [f.stamp_s for f in frames] == [341.072, 342.831, 344.27]


def _independent_raw_trajectory(path: Path) -> np.ndarray:
    """Raw odometry chained with 3x3 homogeneous matrices: T_i = T_{i-1} · H(reset_{i-1})⁻¹ · H(last_i)."""

    def h(x: float, y: float, t: float) -> np.ndarray:
        return np.array([[math.cos(t), -math.sin(t), x], [math.sin(t), math.cos(t), y], [0, 0, 1]])

    poses, chain, first = [], [], None
    with gzip.open(path, "rt", encoding="latin-1") as f:
        for line in f:
            tok = line.split()
            if tok and tok[0] == "ODOM":
                chain.append(tuple(map(float, tok[1:4])))
            elif tok and tok[0] == "FLASER":
                n = int(tok[1])
                gt = tuple(map(float, tok[2 + n : 5 + n]))
                if first is None:
                    first = t = h(*gt)
                else:
                    t = t @ np.linalg.inv(h(*chain[0])) @ h(*chain[-1])
                poses.append([t[0, 2], t[1, 2], math.atan2(t[1, 0], t[0, 0])])
                chain = []
    return np.array(poses)


@needs_radish
def test_dead_reckoning_reproduces_the_raw_log_drift() -> None:
    path = RADISH / "intel-corrected.log.gz"
    frames = read_carmen(path).frames
    gt = np.array([f.gt_pose for f in frames])
    ours = dead_reckon(np.array([f.odom_delta for f in frames]), start=gt[0])
    ref = _independent_raw_trajectory(path)
    np.testing.assert_allclose(ours[:, :2], ref[:, :2], atol=1e-6)
    np.testing.assert_allclose(np.cos(ours[:, 2] - ref[:, 2]), 1.0, atol=1e-9)
    drift = np.hypot(*(ours[-1, :2] - gt[-1, :2]))
    assert drift > 10.0, "raw odometry must drift away from the corrected trajectory"


def _write(tmp_path: Path, text: str, name: str = "bad.log") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


GOOD = "FLASER 3 1 2 3 0 0 0 0 0 0 1.0 h 1.0\nODOM 0.5 0 0 0 0 0 1.0 h 1.0\n"


@pytest.mark.parametrize(
    ("bad_line", "problem"),
    [
        ("FLASER 3 1 2 0 0 0 0 0 0 2.0 h 2.0", "declares 3 readings"),
        ("FLASER 3 1 x 3 0 0 0 0 0 0 2.0 h 2.0", "'x' is not a number"),
        ("FLASER three 1 2 3 0 0 0 0 0 0 2.0 h 2.0", "not a positive integer"),
        ("ODOM 1 2", "ODOM needs 10 tokens"),
        ("FLASER 3 1 2 3 0 nan 0 0 0 0 2.0 h 2.0", "not finite"),
        ("FLASER 4 1 2 3 4 0 0 0 0 0 0 2.0 h 2.0", "4 beams but the log's scans have 3"),
        ("ROBOTLASER1 0 -1.57 3.14 0 80 0.01 0 1 2.0 0 0 0 0 0 0 0 0 0 0 0 0 3.0 h 3.0", "must be positive"),
    ],
)
def test_malformed_line_names_file_and_line(tmp_path: Path, bad_line: str, problem: str) -> None:
    p = _write(tmp_path, "# comment\n" + GOOD + bad_line + "\n" + GOOD)
    with pytest.raises(CarmenFormatError) as err:
        read_carmen(p)
    assert err.value.line_no == 4
    assert f"{p}:4:" in str(err.value) and problem in str(err.value)
    assert isinstance(err.value, InputError)


def test_skip_bad_counts_and_keeps_the_rest(tmp_path: Path) -> None:
    text = GOOD + "FLASER 3 1 2\n" + GOOD + "ODOM a b c 0 0 0 1 h 1\n" + GOOD
    with pytest.raises(CarmenFormatError):
        read_carmen(_write(tmp_path, text))
    imported = read_carmen(_write(tmp_path, text), skip_bad=True)
    assert [line for line, _ in imported.skipped] == [3, 6]
    assert len(imported.frames) == 3 and imported.lines_read == 8


def test_gzip_is_detected_by_content_and_gives_the_same_frames(tmp_path: Path) -> None:
    plain = _write(tmp_path, ACES_EXCERPT, "a.log")
    packed = tmp_path / "a.txt"  # no .gz suffix on purpose
    packed.write_bytes(gzip.compress(ACES_EXCERPT.encode()))
    a, b = read_carmen(plain).frames, read_carmen(packed).frames
    assert all(np.array_equal(x.odom_delta, y.odom_delta) and np.array_equal(x.ranges_m, y.ranges_m)
               for x, y in zip(a, b, strict=True))


def test_truncated_gzip_and_missing_file_are_input_errors(tmp_path: Path) -> None:
    packed = tmp_path / "t.log.gz"
    packed.write_bytes(gzip.compress((ACES_EXCERPT * 50).encode())[:-40])
    with pytest.raises(InputError, match="cannot read the log"):
        read_carmen(packed)
    with pytest.raises(InputError, match="no such log file"):
        read_carmen(tmp_path / "nope.log")


def test_raw_layout_uses_laser_odometry_and_has_no_ground_truth(tmp_path: Path) -> None:
    text = (
        "ODOM 0 0 0 0 0 0 1 h 1\nFLASER 2 1 2 5 5 0 0 0 0 1 h 1\n"
        "ODOM 0.5 0 0 0 0 0 2 h 2\nFLASER 2 1 2 5 5 0 1 0 1.5707963 2 h 2\n"
    )
    imported = read_carmen(_write(tmp_path, text))
    assert imported.layout == "raw" and not imported.has_ground_truth
    np.testing.assert_allclose(imported.frames[1].odom_delta, [1.0, 0.0, 1.5707963])
    with pytest.raises(InputError, match="needs corrected poses"):
        read_carmen(_write(tmp_path, text), synth_odometry=True)


def test_robotlaser1_takes_geometry_from_the_message(tmp_path: Path) -> None:
    # laser mounted 0.1 rad left of the robot's heading: bearings are rotated into the body frame
    line = ("ROBOTLASER1 0 -1.5 3.0 0.75 30 0.01 0 5 1 2 3 4 5 0 1 1 0.2 1 1 0.1 0 0 0 0 0 7.5 h 7.5\n")
    imported = read_carmen(_write(tmp_path, line + line.replace("7.5", "8.5")))
    f = imported.frames[0]
    assert f.n_beams == 5 and f.max_range_m == 30.0 and f.angle_increment_rad == 0.75
    assert f.angle_min_rad == pytest.approx(-1.4)


@needs_radish
def test_orebro_needs_synthesized_odometry() -> None:
    with pytest.raises(InputError, match="--synth-odometry"):
        read_carmen(RADISH / "orebro-corrected.log.gz")


@needs_radish
def test_synthesized_odometry_is_seeded_and_noisy() -> None:
    path = RADISH / "aces-corrected.log.gz"
    a = np.array([f.odom_delta for f in read_carmen(path, synth_odometry=True, seed=3, limit=200).frames])
    b = np.array([f.odom_delta for f in read_carmen(path, synth_odometry=True, seed=3, limit=200).frames])
    c = np.array([f.odom_delta for f in read_carmen(path, synth_odometry=True, seed=4, limit=200).frames])
    clean = read_carmen(path, synth_odometry=True, odom_noise=OdomNoise(
        dist_sigma_frac=0, lateral_sigma_frac=0, dtheta_sigma_rad=0, dtheta_sigma_frac=0,
        heading_bias_rad_per_m=0), limit=200).frames
    truth = np.array([f.odom_delta for f in clean])
    gt = np.array([f.gt_pose for f in clean])
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    # with zero noise the increments rebuild the corrected trajectory exactly
    np.testing.assert_allclose(dead_reckon(truth, gt[0])[:, :2], gt[:, :2], atol=1e-9)
    scale = np.hypot(a[1:, 0], a[1:, 1]) / np.hypot(truth[1:, 0], truth[1:, 1])
    assert 0.02 < np.std(scale) < 0.1  # default dist_sigma_frac = 0.05


@needs_radish
def test_stamps_repaired_or_synthesized() -> None:
    intel = read_carmen(RADISH / "intel-corrected.log.gz")
    assert intel.stamps_source == "log (repaired)" and intel.stamps_repaired == 4
    csail = read_carmen(RADISH / "csail-corrected.log.gz", limit=5)
    assert csail.stamps_source == "synthesized"
    assert [f.stamp_s for f in csail.frames] == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert csail.max_range_m == 50.0 and csail.frames[0].angle_increment_rad == pytest.approx(math.pi / 360)


def test_log_without_scans_is_an_input_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no FLASER / ROBOTLASER1 lines"):
        read_carmen(_write(tmp_path, "# only a comment\nODOM 0 0 0 0 0 0 1 h 1\n"))
    with pytest.raises(ConfigError, match="limit=0"):
        read_carmen(_write(tmp_path, GOOD), limit=0)
    with pytest.raises(ConfigError, match="laser='side'"):
        read_carmen(_write(tmp_path, GOOD), laser="side")
