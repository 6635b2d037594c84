"""Likelihood of the unmapped state T^0 (thesis eq 3.2/3.5; issue #3 fix of its saturation), log domain.

* "recent": the last modelled submap's likelihood ("it looks like what I just drove through");
* "background": the whole map's PCA density (hiermap.observation.background_loglik);
* "calibrated": the node kernel's log-likelihood at d² = τ·σ̃ (σ̃ = the model's median submap spread,
  the kernel variance as the nodes': `exemplar_var_scale`·σ̃/λ): "the nearest node is τ typical spreads
  away", so a node beats T^0 only when the frame lies nearer to it than that;
* "mixture": ½·recent + ½·calibrated (log-sum-exp): never below the constant, and the recent stretch's
  likelihood where that is higher (a corridor that looks like the one just driven).

`robust_floor` is the optional cap on log-likelihood ratios (`loglik_ratio_cap`): every state's
log-likelihood is lifted to at least the frame's best − C (log-sum-exp), so one frame cannot move a
log-ratio by more than C.
"""

from __future__ import annotations

import numpy as np

from hiermap.observation import background_loglik, loglik_from_sqdist
from hiermap.types import EigenModel


def calibrated_loglik(m: EigenModel, lam: int, tau: float, kernel_scale: float, kind: str,
                      var_floor: float) -> float:
    """The node kernel (variance kernel_scale·σ̃/λ) at squared distance τ·σ̃, σ̃ = median submap spread."""
    sigma = float(np.median(m.submap_spreads))
    return float(loglik_from_sqdist(np.array([tau * sigma]), np.array([kernel_scale * sigma]), lam, kind,
                                    var_floor)[0])


def unmapped_loglik(model: str, w: np.ndarray, m: EigenModel, ll_recent: float, ll_calibrated: float,
                    kind: str, var_floor: float, thesis_constant: float) -> float:
    """log p(W_t | T^0) of W_t (λ,) for `model` (recent | background | calibrated | mixture)."""
    if model == "recent":
        return ll_recent
    if model == "background":
        return background_loglik(w, m.eigenvalues, kind, var_floor, thesis_constant)
    if model == "calibrated":
        return ll_calibrated
    return float(np.logaddexp(ll_recent, ll_calibrated) - np.log(2.0))


def robust_floor(ll0: float, ll_nodes: np.ndarray, cap: float) -> tuple[float, np.ndarray]:
    """(T^0, nodes (n,)) log-likelihoods lifted to at least max(all) − cap (soft, log-sum-exp)."""
    floor = max(ll0, float(np.max(ll_nodes))) - cap
    return float(np.logaddexp(ll0, floor)), np.logaddexp(ll_nodes, floor)
