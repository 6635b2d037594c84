"""Figure of the fleet evaluation: PR curves of ours and the single-scan peer, one panel per radius."""

from __future__ import annotations

from pathlib import Path


def plot_fleet_pr(result: dict, path: Path) -> Path:
    """Write the PR curves of an `evaluate_fleet` result (its `radii` blocks) to `path` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    radii = result["radii"]
    fig, axes = plt.subplots(1, len(radii), figsize=(5 * len(radii), 4), squeeze=False)
    for ax, (r, block) in zip(axes[0], radii.items(), strict=True):
        for name, style in (("ours", "-"), ("eigen_nn_node", "--"), ("eigen_nn_frame", ":")):
            c = block[name]
            ax.plot(c["recall"], c["precision"], style, label=f"{name} (F1max {c['f1_max']:.2f})")
        ax.set(xlabel="recall", ylabel="precision", xlim=(0, 1), ylim=(0, 1.02),
               title=f"r = {r} m, {block['n_revisits']} revisits")
        ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
