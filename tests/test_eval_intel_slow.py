"""Full Intel evaluation of the peers (slow: `python -m pytest -m slow tests/test_eval_intel_slow.py`).

method.md §7 quotes, on the SLAM-corrected Intel log at frame level (r = 3 m, 1 rad): best
single-scan peer F1max 0.32 / PR-AUC 0.16, histogram + ICP F1max 0.49 / PR-AUC 0.37, every peer's
recall at 100 % precision ≤ 0.06. Our peers must land near those figures (±0.06)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hiermap.eval.groundtruth import build_ground_truth, gt_poses
from hiermap.eval.protocol import Matches, score_method
from hiermap.eval.suite import run_peer
from hiermap.peers import PEER_NAMES
from schemas.recording import read_frames

INTEL = Path(__file__).resolve().parents[1] / "recordings" / "intel.mcap"


@pytest.mark.slow
def test_peers_on_intel_match_the_quoted_figures() -> None:
    frames = list(read_frames(INTEL))
    gt = build_ground_truth(gt_poses(frames), radius_m=3.0)
    scores = {}
    for name in PEER_NAMES:
        res = run_peer(name, frames, None, 10.0)
        scores[name] = score_method(gt, Matches(res.best_frame, res.score, "frame"), np.arange(len(frames)))
    single = max((scores[n].curve for n in ("scan_context", "histogram", "eigen_nn")), key=lambda c: c.f1_max)
    assert abs(single.f1_max - 0.32) < 0.06 and abs(single.pr_auc - 0.16) < 0.06
    icp = scores["hist_icp"].curve
    assert abs(icp.f1_max - 0.49) < 0.06 and abs(icp.pr_auc - 0.37) < 0.06
    assert all(s.curve.recall_at_100p <= 0.06 for s in scores.values())
