"""Another vehicle's map as seen by this one: its eigen model and node table (thesis §3.4.2, §3.5.1).

A vehicle publishes its appearance model (`EigenModel`: basis U_f, mean Ψ_f, submap Gaussians
W̄^i/σ^i, node means, exemplar frames) at every rebuild, and one `Label` per frame (node → submap,
travelled metres). From these the foreign map keeps, per foreign node i: its submap, its start and
end in the foreign vehicle's travelled metres and the centre c_i (the coordinates of the node
motion model). A local appearance vector s (d,) is projected into the foreign eigenspace,
W_f = U_fᵀ(s − Ψ_f) (eq 3.12–3.13, in the FOREIGN basis), and scored against every foreign node:

* exemplars: max over the node's exemplar frames of an isotropic Gaussian with variance
  `exemplar_var_scale`·σ^i/λ (σ^i of the node's submap, eq 3.21);
* mean: the node's mean eigenframe with its submap's spread; none: the submap Gaussian (eq 3.29).

The candidate nodes are the nodes of the model's completed submaps whose end is known from labels
(the last node of a completed submap ends where the next node starts).
"""

from __future__ import annotations

import numpy as np

from hiermap.errors import InputError
from hiermap.observation import background_loglik, submap_loglik
from hiermap.types import EigenModel, Label


class ForeignMap:
    """One foreign vehicle's published map state (model + labels), incrementally fed."""

    def __init__(self, vehicle: str) -> None:
        if not vehicle:
            raise InputError("foreign vehicle name is empty; pass the peer's name, e.g. 'ugv1'")
        self.vehicle = vehicle
        self.model: EigenModel | None = None
        self._starts: list[float] = []  # travelled metres at each node's first frame
        self._submaps: list[int] = []
        self._last_seq = -1
        self._last_travel = 0.0
        self._n = 0
        self._cache: tuple[int, np.ndarray, float, np.ndarray] | None = None

    # ---- feeding ---------------------------------------------------------------------------------
    def add_label(self, label: Label) -> bool:
        """Append one foreign label (in seq order); returns False for a duplicate/older seq (ignored).

        Raises InputError when the node ids jump (a label was lost): node_id must be the current node
        or the next one."""
        if label.seq <= self._last_seq:
            return False
        nxt = len(self._starts)
        if label.node_id not in (nxt - 1, nxt) or (nxt == 0 and label.node_id != 0):
            raise InputError(f"{self.vehicle} label seq={label.seq}: node_id={label.node_id} after node "
                             f"{nxt - 1}; foreign labels must come in order without gaps (re-fetch history)")
        if label.node_id == nxt:
            self._starts.append(float(label.travelled_m))
            self._submaps.append(int(label.submap_id))
        self._last_seq = int(label.seq)
        self._last_travel = float(label.travelled_m)
        self._refresh()
        return True

    def set_model(self, model: EigenModel) -> None:
        """Use a newer foreign model (older or equal versions are ignored)."""
        if model.basis.ndim != 2 or model.mean.shape != (model.basis.shape[0],):
            raise InputError(f"{self.vehicle} model v{model.version}: mean {model.mean.shape} and basis "
                             f"{model.basis.shape} do not fit (need (d,) and (d, λ))")
        if self.model is not None:
            if model.version <= self.model.version:
                return
            if model.basis.shape != self.model.basis.shape:
                raise InputError(f"{self.vehicle} model v{model.version}: basis {model.basis.shape} but the "
                                 f"stream has {self.model.basis.shape}")
        self.model = model
        self._refresh()

    def _refresh(self) -> None:
        m = self.model
        if m is None or m.node_ids is None or len(m.node_ids) == 0:
            self._n = 0
            return
        n_model = int(m.node_ids[-1]) + 1 if int(m.node_ids[-1]) == len(m.node_ids) - 1 else 0
        known = len(self._starts) - 1  # a node's end is known once the next one started
        self._n = max(0, min(n_model, known))

    # ---- queries ---------------------------------------------------------------------------------
    @property
    def n_nodes(self) -> int:
        """Candidate foreign nodes 0..n-1 (completed submaps, end known)."""
        return self._n

    @property
    def dim(self) -> int | None:
        return None if self.model is None else int(self.model.mean.shape[0])

    def submap_of(self, node: int) -> int:
        return self._submaps[node]

    def tables(self) -> tuple[np.ndarray, float, np.ndarray]:
        """(centres_m (n,), end of the candidate part (m), submap of each node (n,))."""
        n = self._n
        if self._cache is None or self._cache[0] != n:
            starts = np.asarray(self._starts[: n + 1])
            centres = 0.5 * (starts[:n] + starts[1: n + 1])
            end_m = float(starts[n]) if n else 0.0
            self._cache = (n, centres, end_m, np.asarray(self._submaps[:n], np.int64))
        return self._cache[1], self._cache[2], self._cache[3]

    def project(self, s: np.ndarray) -> np.ndarray:
        """(λ,) W_f = U_fᵀ(s − Ψ_f) of a preprocessed local appearance vector s (d,)."""
        m = self.model
        if m is None:
            raise InputError(f"no model of {self.vehicle} yet")
        if s.shape != m.mean.shape:
            raise InputError(f"appearance vector has {s.shape[0]} entries but {self.vehicle}'s model has "
                             f"d={m.mean.shape[0]}; both vehicles must use the same scanner/preprocessing")
        return m.basis.T @ (s - m.mean)

    def node_loglik(self, w: np.ndarray, mode: str, var_scale: float, var_floor: float) -> np.ndarray:
        """(n,) log p(W_f | foreign node i) for the candidate nodes (−inf for a node with no exemplar)."""
        m, n = self.model, self._n
        assert m is not None
        subs = self.tables()[2]
        rows = np.searchsorted(m.submap_ids, subs)
        rows = np.minimum(rows, len(m.submap_ids) - 1)
        spreads = m.submap_spreads[rows]
        if mode == "exemplars" and m.exemplar_nodes is not None and m.exemplar_w is not None:
            k = int(np.searchsorted(m.exemplar_nodes, n))
            out = np.full(n, -np.inf)
            if k == 0:
                return out
            nodes = m.exemplar_nodes[:k]
            ll = submap_loglik(w, m.exemplar_w[:k], var_scale * spreads[nodes], "gaussian", var_floor)
            starts = np.flatnonzero(np.r_[True, nodes[1:] != nodes[:-1]])
            out[nodes[starts]] = np.maximum.reduceat(ll, starts)
            return out
        if mode == "mean" and m.node_means is not None:
            return submap_loglik(w, m.node_means[:n], spreads, "gaussian", var_floor)
        ll_sub = submap_loglik(w, m.submap_means, m.submap_spreads, "gaussian", var_floor)
        return ll_sub[rows]

    def background_loglik(self, w: np.ndarray, var_floor: float) -> float:
        """log p(W_f | T^0): the whole foreign map's PCA density N(0, diag(eigenvalues))."""
        assert self.model is not None
        return background_loglik(w, self.model.eigenvalues, "gaussian", var_floor, -0.5)
