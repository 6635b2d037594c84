"""Wire messages of the eigenspace stage (thesis §3.4, eq 3.12-3.21): EigenFrame, EigenModel."""

from __future__ import annotations

from typing import Annotated

import numpy as np
from pydantic import Field

from hiermap import types as core
from schemas.base import WireMessage
from schemas.fields import Arr
from schemas.msg_common import (
    MAX_BEAMS,
    MAX_EIGEN_DIM,
    MAX_EXEMPLARS,
    MAX_SUBMAPS,
    Seq,
    VehicleName,
    _f64,
    _i64,
)


class EigenFrame(WireMessage):
    """W_t = U^T (s - Psi) of one frame (eq 3.12-3.13), w (lambda,) float64, and the model version
    used (-1: no model yet, w empty)."""

    SCHEMA = "hiermap.EigenFrame"
    VERSION = 1
    DIM_CAPS = {"lam": MAX_EIGEN_DIM}

    vehicle: VehicleName
    seq: Seq
    model_version: Annotated[int, Field(ge=-1)]
    w: Annotated[np.ndarray, Arr("float64", ("lam",))]

    @classmethod
    def from_core(cls, ef: core.EigenFrame, *, vehicle: str = "ugv1") -> EigenFrame:
        return cls(vehicle=vehicle, seq=ef.seq, model_version=ef.model_version, w=_f64(ef.w))

    def to_core(self) -> core.EigenFrame:
        return core.EigenFrame(seq=self.seq, model_version=self.model_version, w=self.w)


class EigenModel(WireMessage):
    """The eigenspace after a rebuild (§3.4, §3.6.7): mean (d,), basis (d, lam), and the Gaussians of
    the completed submaps: ids (n,), means (n, lam), spreads (n,) >= 0, counts (n,) >= 0; eigenvalues
    (lam,) >= 0 (variances along U's columns, for the T^0 background model) or None; the node
    appearance of the completed submaps' nodes: node_ids (m,), node_means (m, lam), node_counts (m,),
    or None; stored exemplar frames: exemplar_nodes (k,) and their eigenframes exemplar_w (k, lam),
    or None."""

    SCHEMA = "hiermap.EigenModel"
    VERSION = 1
    DIM_CAPS = {"d": MAX_BEAMS, "lam": MAX_EIGEN_DIM, "n": MAX_SUBMAPS, "m": MAX_SUBMAPS, "k": MAX_EXEMPLARS}

    vehicle: VehicleName
    seq: Seq
    version: Annotated[int, Field(ge=0)]
    mean: Annotated[np.ndarray, Arr("float64", ("d",))]
    basis: Annotated[np.ndarray, Arr("float64", ("d", "lam"))]
    submap_ids: Annotated[np.ndarray, Arr("int64", ("n",), ge=0)]
    submap_means: Annotated[np.ndarray, Arr("float64", ("n", "lam"))]
    submap_spreads: Annotated[np.ndarray, Arr("float64", ("n",), ge=0.0)]
    submap_counts: Annotated[np.ndarray, Arr("int64", ("n",), ge=0)]
    eigenvalues: Annotated[np.ndarray | None, Arr("float64", ("lam",), ge=0.0, optional=True)] = None
    node_ids: Annotated[np.ndarray | None, Arr("int64", ("m",), ge=0, optional=True)] = None
    node_means: Annotated[np.ndarray | None, Arr("float64", ("m", "lam"), optional=True)] = None
    node_counts: Annotated[np.ndarray | None, Arr("int64", ("m",), ge=0, optional=True)] = None
    exemplar_nodes: Annotated[np.ndarray | None, Arr("int64", ("k",), ge=0, optional=True)] = None
    exemplar_w: Annotated[np.ndarray | None, Arr("float64", ("k", "lam"), optional=True)] = None

    @classmethod
    def from_core(cls, m: core.EigenModel, *, vehicle: str = "ugv1") -> EigenModel:
        return cls(
            vehicle=m.vehicle or vehicle,
            seq=m.seq,
            version=m.version,
            mean=_f64(m.mean),
            basis=_f64(m.basis),
            submap_ids=_i64(m.submap_ids),
            submap_means=_f64(m.submap_means),
            submap_spreads=_f64(m.submap_spreads),
            submap_counts=_i64(m.submap_counts),
            eigenvalues=None if m.eigenvalues is None else _f64(m.eigenvalues),
            node_ids=None if m.node_ids is None else _i64(m.node_ids),
            node_means=None if m.node_means is None else _f64(m.node_means),
            node_counts=None if m.node_counts is None else _i64(m.node_counts),
            exemplar_nodes=None if m.exemplar_nodes is None else _i64(m.exemplar_nodes),
            exemplar_w=None if m.exemplar_w is None else _f64(m.exemplar_w),
        )

    def to_core(self) -> core.EigenModel:
        return core.EigenModel(
            version=self.version,
            seq=self.seq,
            mean=self.mean,
            basis=self.basis,
            submap_ids=self.submap_ids,
            submap_means=self.submap_means,
            submap_spreads=self.submap_spreads,
            submap_counts=self.submap_counts,
            vehicle=self.vehicle,
            eigenvalues=self.eigenvalues,
            node_ids=self.node_ids,
            node_means=self.node_means,
            node_counts=self.node_counts,
            exemplar_nodes=self.exemplar_nodes,
            exemplar_w=self.exemplar_w,
        )
