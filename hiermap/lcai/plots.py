"""Plots of an LCAI evaluation: configurations over the image (thesis Fig 4.17–4.21) and the
per-submap error of every method (Fig 4.24). matplotlib (Agg) is imported inside the functions."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hiermap.lcai.image import to_gray, world_to_pixel
from hiermap.se2 import transform_points


def plot_configurations(
    ev, path: Path, methods: tuple[str, ...] = ("odometry", "mapping_only", "appearance_only", "lcai")
) -> Path:
    """One panel per method: the submap clouds at the method's poses over the image, gt origins."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = tuple(m for m in methods if m in ev.methods)
    fig, axes = plt.subplots(1, len(methods), figsize=(5 * len(methods), 5), squeeze=False)
    gray = to_gray(ev.image)
    gt_uv = world_to_pixel(ev.image, ev.gt[:, :2])
    colors = plt.cm.tab20(np.linspace(0, 1, max(len(ev.clouds), 2)))
    for ax, name in zip(axes[0], methods, strict=True):
        r = ev.methods[name]
        ax.imshow(gray, cmap="gray", vmin=0, vmax=1)
        for s, c in enumerate(ev.clouds):
            if c.shape[0]:
                uv = world_to_pixel(ev.image, transform_points(r.poses[s], c))
                ax.plot(uv[:, 0], uv[:, 1], ".", ms=1, color=colors[s % len(colors)])
        uv = world_to_pixel(ev.image, r.poses[:, :2])
        ax.plot(uv[:, 0], uv[:, 1], "-o", ms=2, lw=0.8, color="red", label="origins")
        ax.plot(gt_uv[:, 0], gt_uv[:, 1], "x", ms=4, color="lime", label="ground truth")
        ax.set_title(f"{name}: RMS {r.rms_m:.2f} m")
        ax.set_axis_off()
    axes[0][0].legend(loc="lower left", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_errors(ev, path: Path) -> Path:
    """Per-submap origin error (m) of every method (Fig 4.24)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    for name, r in ev.methods.items():
        ax.plot(np.arange(r.errors_m.shape[0]), r.errors_m, "-o", ms=3, label=f"{name} ({r.rms_m:.2f} m)")
    ax.set_xlabel("submap")
    ax.set_ylabel("origin error (m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
