"""Banded motion models of the topological Bayes filter (thesis §3.5.2, eq 3.30, 3.33–3.36).

Node motion (Erratum, method.md §3): a Gaussian in the *signed forward* displacement. The thesis
counts nodes, u = round(v/φ_node) and p(T^i|T^j,u) ∝ exp(−(u − (i − j))²/σ_t²); here the same model
is written in metres along the mapped path, so nodes shortened by a submap shift are handled:
p(i|j, Δ) ∝ exp(−(Δ − (c_i − c_j))² / (2σ²)) with c the node centres (travelled metres). Targets are
cut to |Δ − (c_i − c_j)| ≤ band_sigmas·σ, so a step costs O(nodes × band) instead of O(N²). The
Gaussian mass predicted beyond the end of the mapped part goes to T^0.

Submap motion (eq 3.36): on a reported shift, mass moves to the first node of the next submap with
probability γ and stays with 1 − γ (the next submap of the last mapped one is T^0 here: it is the
unmapped stretch being driven now).
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtr


def banded_node_prediction(p_nodes: np.ndarray, centres_m: np.ndarray, end_m: float, delta_m: float,
                           sigma_m: float, band_sigmas: float = 3.0) -> tuple[np.ndarray, float]:
    """Predict node probabilities (n,) after moving `delta_m` forward.

    centres_m: (n,) increasing node centres (travelled metres); end_m: where the mapped part ends.
    Returns (predicted (n,), mass that left the mapped part to T^0).
    """
    n = p_nodes.shape[0]
    out = np.zeros(n)
    if n == 0:
        return out, 0.0
    src = np.flatnonzero(p_nodes > 0.0)
    if src.size == 0:
        return out, 0.0
    target_m = centres_m[src] + delta_m
    lo = np.searchsorted(centres_m, target_m - band_sigmas * sigma_m, side="left")
    hi = np.searchsorted(centres_m, target_m + band_sigmas * sigma_m, side="right")
    width = int(np.max(hi - lo)) if src.size else 0
    beyond = 1.0 - ndtr((end_m - target_m) / sigma_m)  # fraction predicted past the mapped end
    left = float(np.sum(p_nodes[src] * beyond))
    if width == 0:
        return out, float(np.sum(p_nodes[src]))
    idx = lo[:, None] + np.arange(width)[None, :]
    valid = idx < hi[:, None]
    idx_c = np.minimum(idx, n - 1)
    w = np.exp(-0.5 * ((centres_m[idx_c] - target_m[:, None]) / sigma_m) ** 2) * valid
    z = w.sum(axis=1)
    stay = p_nodes[src] * (1.0 - beyond)
    no_target = z <= 0.0
    left += float(np.sum(stay[no_target]))
    scale = np.where(no_target, 0.0, stay / np.where(no_target, 1.0, z))
    np.add.at(out, idx_c[valid], (w * scale[:, None])[valid])
    return out, left


def submap_shift_prediction(p_nodes: np.ndarray, first_node_of_next: np.ndarray,
                            gamma: float) -> tuple[np.ndarray, float]:
    """Eq 3.36 at node level: move each node's mass with prob γ to the first node of its next submap.

    first_node_of_next: (n,) index of the first node of each node's next submap, or −1 when that
    submap is not mapped (the mass goes to T^0).
    Returns (predicted (n,), mass sent to T^0).
    """
    out = (1.0 - gamma) * p_nodes
    moved = gamma * p_nodes
    has = first_node_of_next >= 0
    np.add.at(out, first_node_of_next[has], moved[has])
    return out, float(np.sum(moved[~has]))
