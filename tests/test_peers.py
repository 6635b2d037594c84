"""Peer methods on seeded synthetic scans: a room with random boxes, a loop driven twice; every peer
must find the first lap's place for most second-lap frames, and respect the exclusion window."""

from __future__ import annotations

import numpy as np
import pytest

from hiermap.eval.groundtruth import build_ground_truth, gt_poses, odometry_travelled_m
from hiermap.eval.protocol import Matches, correct_mask
from hiermap.peers.eigen_nn import EigenNNPeer
from hiermap.peers.hist_icp import HistIcpPeer
from hiermap.peers.histogram import RangeHistogramPeer
from hiermap.peers.icp import icp, se2
from hiermap.peers.scan_context import ScanContextPeer
from hiermap.peers.seqslam import SeqSlamPeer
from hiermap.types import Frame

N_BEAMS = 180
MAX_RANGE = 30.0


def _segments(rng: np.random.Generator) -> np.ndarray:
    """(m, 4) wall segments: a 60 x 40 m hall and random boxes off a 40 x 20 m loop corridor."""
    segs = [[-10, -10, 50, -10], [50, -10, 50, 30], [50, 30, -10, 30], [-10, 30, -10, -10]]
    for _ in range(40):
        while True:
            cx, cy = rng.uniform(-8, 48), rng.uniform(-8, 28)
            near_path = (-3 < cx < 43 and (abs(cy) < 3 or abs(cy - 20) < 3)) or (
                -3 < cy < 23 and (abs(cx) < 3 or abs(cx - 40) < 3)
            )
            if not near_path:
                break
        w, h = rng.uniform(0.5, 3.0, 2)
        x0, y0, x1, y1 = cx - w, cy - h, cx + w, cy + h
        segs += [[x0, y0, x1, y0], [x1, y0, x1, y1], [x1, y1, x0, y1], [x0, y1, x0, y0]]
    return np.array(segs, float)


def _raycast(pose: np.ndarray, segs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    ang = pose[2] - np.pi / 2 + np.pi / N_BEAMS * np.arange(N_BEAMS)
    d = np.column_stack([np.cos(ang), np.sin(ang)])  # (b, 2)
    p, q = segs[:, :2], segs[:, 2:] - segs[:, :2]  # (m, 2)
    o = pose[:2]
    den = d[:, None, 0] * q[None, :, 1] - d[:, None, 1] * q[None, :, 0]
    w = p[None] - o
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[..., 0] * q[None, :, 1] - w[..., 1] * q[None, :, 0]) / den
        u = (w[..., 0] * d[:, None, 1] - w[..., 1] * d[:, None, 0]) / den
    hit = (np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1)
    r = np.where(hit, t, np.inf).min(axis=1)
    r = r + rng.normal(0, 0.02, N_BEAMS)
    return np.where(r < MAX_RANGE, r, MAX_RANGE).astype(np.float32)


def _loop_poses() -> np.ndarray:
    pts = []
    for (x0, y0), (x1, y1) in zip([(0, 0), (40, 0), (40, 20), (0, 20)], [(40, 0), (40, 20), (0, 20), (0, 0)],
                                  strict=True):
        n = int(np.hypot(x1 - x0, y1 - y0))
        th = np.arctan2(y1 - y0, x1 - x0)
        for k in range(n):
            pts.append([x0 + (x1 - x0) * k / n, y0 + (y1 - y0) * k / n, th])
    return np.array(pts)


def _rel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, s = np.cos(a[2]), np.sin(a[2])
    dx, dy = b[:2] - a[:2]
    return np.array([c * dx + s * dy, -s * dx + c * dy, (b[2] - a[2] + np.pi) % (2 * np.pi) - np.pi])


@pytest.fixture(scope="module")
def frames() -> list[Frame]:
    rng = np.random.default_rng(7)
    segs = _segments(rng)
    lap = _loop_poses()
    poses = np.vstack([lap, lap + rng.normal(0, [0.3, 0.3, 0.05], lap.shape)])  # second lap jittered
    out = []
    for i, pose in enumerate(poses):
        delta = _rel(poses[i - 1], pose) if i else np.zeros(3)
        scan = _raycast(pose, segs, rng)
        out.append(Frame(i, float(i), scan, -np.pi / 2, np.pi / N_BEAMS, MAX_RANGE, delta, pose))
    return out


PEERS = [RangeHistogramPeer, ScanContextPeer, HistIcpPeer, EigenNNPeer, SeqSlamPeer]


@pytest.mark.parametrize("peer_cls", PEERS, ids=lambda c: c.name)
def test_peer_finds_second_lap_places(peer_cls, frames) -> None:  # noqa: ANN001
    res = peer_cls().run(frames)
    gt = build_ground_truth(gt_poses(frames), radius_m=3.0)
    assert gt.n_revisits > 100
    ok = correct_mask(gt, Matches(res.best_frame, res.score, "frame"), np.arange(len(frames)))
    rate = ok[gt.revisit].mean()
    assert rate > 0.6, f"{peer_cls.name}: only {rate:.2f} of revisits matched"
    # confident answers are the right ones more often than not
    top = np.argsort(-np.where(gt.revisit, res.score, -np.inf))[:50]
    assert ok[top].mean() > 0.8
    assert res.ms_per_frame > 0


@pytest.mark.parametrize("peer_cls", PEERS, ids=lambda c: c.name)
def test_peer_respects_exclusion_window(peer_cls, frames) -> None:  # noqa: ANN001
    peer = peer_cls()
    peer.cfg = peer.cfg.model_copy(update={"exclusion_m": 25.0})
    res = peer.run(frames[:120])
    s = odometry_travelled_m(frames[:120])
    named = np.flatnonzero(res.best_frame >= 0)
    assert len(named) > 50
    assert np.all(s[named] - s[res.best_frame[named]] > 25.0)
    assert np.all(res.best_frame[s < 25.0] == -1)  # nothing to match in the first 25 m


def test_icp_recovers_a_known_transform() -> None:
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(3)
    target = np.vstack([np.column_stack([np.linspace(0, 10, 100), np.zeros(100)]),
                        np.column_stack([np.zeros(80), np.linspace(0, 8, 80)]),
                        np.column_stack([np.linspace(0, 10, 100), np.full(100, 8.0)])])
    T = se2(0.4, -0.3, 0.15)
    Ti = np.linalg.inv(T)
    src = target @ Ti[:2, :2].T + Ti[:2, 2] + rng.normal(0, 0.01, target.shape)
    res = icp(src, cKDTree(target), target, np.eye(3))
    assert np.allclose(res.T, T, atol=0.03)
    assert res.inlier_ratio > 0.95 and res.rms_m < 0.05
