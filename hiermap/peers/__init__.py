"""Peer loop-closure methods run by the evaluation on the same frames (method.md §7 "Peers").

Each peer is a small class with a pydantic config and one method `run(frames) -> PeerResult`
naming one earlier frame (outside the exclusion window) per query, with a confidence:

* `scan_context.ScanContextPeer` — Scan Context adapted to 2D (Kim & Kim, IROS 2018);
* `histogram.RangeHistogramPeer` — range histogram + 1-D Wasserstein distance;
* `hist_icp.HistIcpPeer` — histogram top-10 verified by point-to-point ICP (Besl & McKay 1992);
* `eigen_nn.EigenNNPeer` — single-scan nearest neighbour in the PCA eigenspace (thesis §3.4);
* `seqslam.SeqSlamPeer` — SeqSLAM-style sequence match over eigenframes (Milford & Wyeth, ICRA 2012).
"""

PEER_NAMES = ("scan_context", "histogram", "hist_icp", "eigen_nn", "seqslam")
