"""Submap observation models p(z_t | S^i) in the eigenspace (thesis §3.4.2.2, eq 3.20–3.23), log domain.

* "thesis": eq 3.23 as printed, log p = −½ ‖W̄^i − W_t‖² / (σ^i)², with σ^i of eq 3.21 (a mean
  *squared* distance, so it is squared twice; Erratum, method.md §2).
* "gaussian" (default): a normalised isotropic Gaussian in λ dimensions with per-submap variance
  v_i = σ^i/λ: log p = −(λ/2) log(2π v_i) − ‖W̄^i − W_t‖² / (2 v_i).

Nodes with exemplar frames (node-appearance extension, docs/method-impl.md) use the same kernel
around their nearest exemplar (`NearestExemplar`, kept per model by the filter; the reference form
`nearest_exemplar_loglik` gives the same values). The unmapped state T^0 may use a
background log-likelihood: for "gaussian" the density of W_t under the whole map's distribution
N(0, diag(eigenvalues)) (the PCA model itself), for "thesis" a constant.
"""

from __future__ import annotations

import numpy as np

LOG_2PI = float(np.log(2.0 * np.pi))


def submap_loglik(w: np.ndarray, means: np.ndarray, spreads: np.ndarray, kind: str,
                  var_floor: float) -> np.ndarray:
    """(n,) log p(W_t | S^i) for W_t (λ,), submap means (n, λ) and spreads σ^i (n,) (eq 3.21 units)."""
    return loglik_from_sqdist(np.sum((means - w) ** 2, axis=1), spreads, w.shape[0], kind, var_floor)


def loglik_from_sqdist(d2: np.ndarray, spreads: np.ndarray, lam: int, kind: str,
                       var_floor: float) -> np.ndarray:
    """The same models from squared distances d2 (n,) = ‖W̄^i − W_t‖² and spreads σ^i (n,)."""
    if kind == "thesis":
        sig = np.maximum(spreads, var_floor * lam)
        return -0.5 * d2 / sig**2
    v = np.maximum(spreads / lam, var_floor)
    return -0.5 * lam * (LOG_2PI + np.log(v)) - 0.5 * d2 / v


def background_loglik(w: np.ndarray, eigenvalues: np.ndarray | None, kind: str, var_floor: float,
                      thesis_constant: float) -> float:
    """log-likelihood of W_t (λ,) under 'not in the mapped part' (T^0)."""
    if kind == "thesis" or eigenvalues is None:
        return float(thesis_constant)
    e = np.maximum(eigenvalues, var_floor)
    return float(-0.5 * np.sum(LOG_2PI + np.log(e) + w**2 / e))


class NearestExemplar:
    """Per-node nearest-exemplar log-likelihoods for one EigenModel; built once per model.

    exemplar_w: (k, λ) exemplar eigenframes; exemplar_nodes: (k,) their node ids, sorted. All
    exemplars of a node share its variance, so a node's best exemplar is its nearest: per frame one
    float32 mat-vec over the exemplars of the first n nodes (k × λ), then a minimum over each node's
    exemplars through a padded (most exemplars per node × nodes) index. Everything that depends only
    on the model and n (the index prefix, the kernels' normalisers) is computed when n changes, not
    every frame. The values are exactly those of a segmented `np.minimum.reduceat` over the same d²
    (a minimum is exact), so the result does not depend on this layout.
    """

    def __init__(self, exemplar_w: np.ndarray, exemplar_nodes: np.ndarray) -> None:
        self.E = np.ascontiguousarray(exemplar_w, dtype=np.float32)
        self.e2 = np.einsum("ij,ij->i", self.E, self.E)
        self.nodes = np.asarray(exemplar_nodes)
        k = self.nodes.shape[0]
        starts = np.flatnonzero(np.r_[True, self.nodes[1:] != self.nodes[:-1]]) if k else np.zeros(0, int)
        self.has = self.nodes[starts]  # node ids that have exemplars, increasing
        counts = np.diff(np.append(starts, k))
        width = int(counts.max()) if k else 0
        idx = starts[None, :] + np.arange(width)[:, None]  # (width, nodes): a node per column
        idx[np.arange(width)[:, None] >= counts[None, :]] = k  # padding → the +inf slot
        self.idx = idx
        self._d2 = np.empty(k + 1, np.float32)
        self._d2[k] = np.inf
        self.n = -1  # nodes fixed by the last `prepare`
        self._kind = "gaussian"
        self._prefix: tuple[int, int, np.ndarray, np.ndarray] = (0, 0, np.zeros(0), np.zeros(0))

    def prepare(self, n: int, node_spreads: np.ndarray, lam: int, kind: str, var_floor: float) -> None:
        """Fix the first n nodes (node_spreads (n,): σ of each node's kernel); O(n), call when n changes."""
        k = int(np.searchsorted(self.nodes, n))  # exemplars of the first n nodes
        j = int(np.searchsorted(self.has, n))  # nodes among them that have exemplars
        sp = node_spreads[self.has[:j]]
        if kind == "thesis":
            a, b = np.zeros(j), np.maximum(sp, var_floor * lam) ** 2
        else:  # the two terms of loglik_from_sqdist, evaluated the same way
            v = np.maximum(sp / lam, var_floor)
            a, b = -0.5 * lam * (LOG_2PI + np.log(v)), v
        self.n, self._kind, self._prefix = n, kind, (k, j, a, b)

    def loglik(self, w: np.ndarray) -> np.ndarray:
        """(n,) log-likelihood of nodes 0..n-1 (n of the last `prepare`) for W_t (λ,); −inf if no exemplar."""
        k, j, a, b = self._prefix
        out = np.full(self.n, -np.inf)
        if k == 0:
            return out
        w32 = w.astype(np.float32)
        t = self.E[:k] @ w32
        t *= 2.0
        np.subtract(self.e2[:k], t, out=t)
        t += float(w32 @ w32)
        d2 = self._d2
        np.maximum(t, 0.0, out=d2[:k])
        d2min = np.take(d2, self.idx[:, :j]).min(axis=0).astype(np.float64)
        has = self.has[:j]
        if self._kind == "thesis":
            out[has] = -0.5 * d2min / b
        else:
            out[has] = a - 0.5 * d2min / b
        return out


def nearest_exemplar_loglik(w: np.ndarray, E: np.ndarray, e2: np.ndarray, ex_nodes: np.ndarray, n: int,
                            node_spreads: np.ndarray, kind: str, var_floor: float) -> np.ndarray:
    """(n,) log-likelihood of nodes 0..n-1 from their nearest exemplar (−inf for a node without one).

    E: (k, λ) float32 exemplar eigenframes with sorted node ids `ex_nodes` (k,) and squared norms
    e2 (k,); node_spreads: (n,) σ of each node's kernel. All exemplars of a node share its variance,
    so the best exemplar is the nearest: one float32 mat-vec and a segmented minimum. (The reference
    form; the filter keeps a `NearestExemplar` per model, which gives the same values.)
    """
    k = int(np.searchsorted(ex_nodes, n))  # exemplars of the first n nodes
    out = np.full(n, -np.inf)
    if k == 0:
        return out
    w32 = w.astype(np.float32)
    d2 = np.maximum(e2[:k] - 2.0 * (E[:k] @ w32) + float(w32 @ w32), 0.0)
    nodes = ex_nodes[:k]
    starts = np.flatnonzero(np.r_[True, nodes[1:] != nodes[:-1]])
    has = nodes[starts]
    d2min = np.minimum.reduceat(d2, starts).astype(np.float64)
    out[has] = loglik_from_sqdist(d2min, node_spreads[has], w.shape[0], kind, var_floor)
    return out
