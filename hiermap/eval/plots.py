"""Figures of an evaluation (matplotlib, Agg backend, imported lazily inside each function).

* `plot_pr_curves` — PR curves of every method, one panel per radius (node level, and frame level
  dashed), the protocol of method.md §7;
* `plot_trajectory` — the ground-truth trajectory with our claimed loop closures at an operating
  point (the F1max threshold): true positives green, false positives red (a line from the query to
  the nearest frame of the named node), missed revisits orange;
* `plot_posterior` — belief over node ids against frame (like thesis Figs 3.26–3.36): an image of
  the recorded top-k posterior, the T^0 mass as the bottom row (id −1), and the nodes that hold a
  ground-truth match of each frame as white dots.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from hiermap.eval.groundtruth import GroundTruth
from hiermap.eval.protocol import Matches, correct_mask
from hiermap.eval.scoring import PRCurve
from hiermap.types import Belief


def _plt():  # noqa: ANN202
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_pr_curves(
    curves: dict[float, dict[str, dict[str, PRCurve]]], path: str | Path, title: str = ""
) -> Path:
    """curves: radius -> level ("node"/"frame") -> method -> PRCurve. Writes a PNG, returns its path."""
    plt = _plt()
    radii = sorted(curves)
    fig, axes = plt.subplots(1, len(radii), figsize=(6.2 * len(radii), 5.2), squeeze=False)
    cmap = plt.get_cmap("tab10")
    for ax, r in zip(axes[0], radii, strict=True):
        methods = list(curves[r]["node"])
        for i, m in enumerate(methods):
            for level, ls in (("node", "-"), ("frame", ":")):
                c = curves[r][level].get(m)
                if c is None or not len(c.recall):
                    continue
                label = f"{m} ({level}) F1max {c.f1_max:.2f}"
                ax.plot(np.r_[0, c.recall], np.r_[1, c.precision], ls, color=cmap(i % 10),
                        lw=2.0 if m == "hiermap" else 1.3, label=label, drawstyle="steps-post")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("recall (over ground-truth revisits)")
        ax.set_ylabel("precision")
        n_rev = next(iter(curves[r]["node"].values())).n_revisits
        ax.set_title(f"r = {r:g} m, heading ≤ 1 rad ({n_rev} revisits)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_trajectory(
    gt: GroundTruth, matches: Matches, nodes: np.ndarray, path: str | Path, title: str = "",
    threshold: float = -np.inf,
) -> Path:
    """Ground truth with the claims of `matches` (node level) at confidence >= threshold, coloured
    by correctness (pass the F1max threshold to show the best operating point)."""
    plt = _plt()
    xy = gt.poses[:, :2]
    ok = correct_mask(gt, matches, nodes)
    claimed = (matches.target >= 0) & (matches.score >= threshold)
    fig, ax = plt.subplots(figsize=(8, 8))
    ax.plot(xy[:, 0], xy[:, 1], "-", color="0.6", lw=0.8, label="ground truth")
    for t in np.flatnonzero(claimed):
        members = np.flatnonzero(nodes == matches.target[t])
        if not len(members):
            continue
        j = members[np.argmin(np.hypot(*(xy[members] - xy[t]).T))]
        color = "tab:green" if ok[t] else "tab:red"
        ax.plot([xy[t, 0], xy[j, 0]], [xy[t, 1], xy[j, 1]], "-", color=color, lw=0.5, alpha=0.5)
    ax.scatter(*xy[claimed & ok].T, s=9, c="tab:green", label=f"true positive ({int((claimed & ok).sum())})")
    ax.scatter(*xy[claimed & ~ok].T, s=9, c="tab:red", label=f"false positive ({int((claimed & ~ok).sum())})")
    missed = gt.revisit & ~(claimed & ok)
    ax.scatter(*xy[missed].T, s=5, c="tab:orange", marker="x", label=f"missed revisit ({int(missed.sum())})")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or f"loop closures at r = {gt.radius_m:g} m, confidence >= {threshold:.3g}")
    ax.legend(fontsize=8, loc="best")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def posterior_image(beliefs: Sequence[Belief], n_nodes: int) -> np.ndarray:
    """(n_nodes + 1, n_frames) posterior: row 0 is T^0 (p_unmapped), row 1 + k node k (top-k only)."""
    img = np.zeros((n_nodes + 1, len(beliefs)))
    for i, b in enumerate(beliefs):
        img[0, i] = b.p_unmapped
        for p in b.topk:
            if 0 <= p.node_id < n_nodes:
                img[1 + p.node_id, i] = p.prob
    return img


def plot_posterior(
    beliefs: Sequence[Belief], gt: GroundTruth, nodes: np.ndarray, path: str | Path, title: str = ""
) -> Path:
    """Posterior over node ids vs frame, with ground-truth matched nodes overlaid."""
    plt = _plt()
    n_nodes = int(nodes.max()) + 1 if len(nodes) else 1
    img = posterior_image(beliefs, n_nodes)
    fig, ax = plt.subplots(figsize=(11, 6))
    extent = (-0.5, len(beliefs) - 0.5, -1.5, n_nodes - 0.5)
    im = ax.imshow(
        img, aspect="auto", origin="lower", cmap="viridis", vmin=0, vmax=1,
        interpolation="nearest", extent=extent,
    )
    ts, js = np.nonzero(gt.near)
    if len(ts):
        pairs = np.unique(np.column_stack([ts, nodes[js]]), axis=0)
        ax.scatter(pairs[:, 0], pairs[:, 1], s=1.5, c="white", alpha=0.7, label="ground-truth node")
    ax.plot(np.arange(len(nodes)), nodes, "-", color="tab:red", lw=0.6, alpha=0.7, label="node being built")
    ax.set_xlabel("frame")
    ax.set_ylabel("node id (−1 = T⁰, not in the map)")
    ax.set_title(title or "posterior over topological nodes (top-k)")
    ax.legend(loc="upper left", fontsize=8, markerscale=4)
    fig.colorbar(im, ax=ax, label="p(T_t)")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
