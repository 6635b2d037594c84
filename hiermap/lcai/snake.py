"""Stage 2 of LCAI: active-contour (SNAKE) refinement of the submap chain in a GVF field (thesis §4.4).

Each iteration moves every submap by the balance of two forces (eq 4.38):

* External (eq 4.43, + torque): each projected point j of submap s asks to move by
  F_j = step · V̂(u_j, v_j), the GVF direction (V̂ = V/√(|V|²+κ²)). Stacking the points' Jacobians
  J_j = [I₂ | ⊥(q_j − o_s)] (translation and rotation of the rigid submap about its origin o_s), the
  submap's generalized force is Σ_j J_jᵀF_j / σ²: its translational part is N_s × the mean GVF of
  eq 4.43 and its rotational part is the torque of the field about the origin.
* Internal: −ε∇E_M = ε(B − A·L) (eq 4.44–4.52), with A, B from the chain linearized at the
  current poses (the Jacobians of eq 4.45–4.46 for every consecutive pair and, for the loop
  penalty C, for every loop pair).

**Decision (stability):** the thesis adds both forces explicitly; with stiff P_s that explicit step
oscillates. We take the semi-implicit step of Kass et al.'s snakes: solve
(K + 2εA + 2A_C) δ = Σ J_jᵀF_j/σ² + 2ε(B − A·L) + (loop term), K = Σ J_jᵀJ_j/σ² (the image's
Gauss–Newton stiffness), so a balanced configuration (δ = 0) is exactly where the forces cancel.
A step that would raise E = E_ext + ε·E_M + C is rejected and the external step length is halved
(the forces balance within it); the iteration stops at balance (no submap moves more than
`snake_tol_px`, or the step has shrunk below it) or after `snake_iterations`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from hiermap.lcai.config import LcaiConfig
from hiermap.lcai.energy import EnergyModel
from hiermap.lcai.image import bilinear, pixel_dir_to_world, world_to_pixel
from hiermap.se2 import relative, transform_points, wrap_angle

log = logging.getLogger(__name__)


@dataclass
class SnakeResult:
    poses: np.ndarray  # (n, 3)
    energies: np.ndarray  # (k+1,) E before the first and after every accepted iteration
    iterations: int


def _pair_jacobians(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Residual rel(a, b) and its Jacobians wrt a and b, for poses (m, 3) -> (m,3), (m,3,3), (m,3,3)."""
    rel = relative(a, b)
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    m = a.shape[0]
    Ja = np.zeros((m, 3, 3))
    Jb = np.zeros((m, 3, 3))
    Ja[:, 0, 0], Ja[:, 0, 1] = -c, -s
    Ja[:, 1, 0], Ja[:, 1, 1] = s, -c
    Ja[:, 0, 2] = -s * dx + c * dy
    Ja[:, 1, 2] = -c * dx - s * dy
    Ja[:, 2, 2] = -1.0
    Jb[:, 0, 0], Jb[:, 0, 1] = c, s
    Jb[:, 1, 0], Jb[:, 1, 1] = -s, c
    Jb[:, 2, 2] = 1.0
    return rel, Ja, Jb


def _accumulate(H: np.ndarray, g: np.ndarray, ia, ib, r, Ja, Jb, W, scale: float) -> None:
    """Add scale·JᵀWJ and scale·JᵀWr of pair residuals into block arrays H (n,n,3,3), g (n,3)."""
    for Ji, i in ((Ja, ia), (Jb, ib)):
        np.add.at(g, i, scale * np.einsum("mki,mkl,ml->mi", Ji, W, r))
        for Jk, k in ((Ja, ia), (Jb, ib)):
            np.add.at(H, (i, k), scale * np.einsum("mki,mkl,mlj->mij", Ji, W, Jk))


class Snake:
    """GVF snake over the chain; `run(poses)` refines (n, 3) poses."""

    def __init__(
        self,
        model: EnergyModel,
        field_px: np.ndarray,
        points: np.ndarray,
        mask: np.ndarray,
        cfg: LcaiConfig,
        road_force_px: np.ndarray | None = None,
    ) -> None:
        """field_px: GVF (H, W, 2) in pixel axes; points: (n, K, 2) local points; mask: (n, K) valid.
        road_force_px: (H, W, 2) unit force towards the road (road.py) on the model's path points."""
        self.model = model
        self.field = field_px
        self.points = points
        self.mask = mask
        self.cfg = cfg
        mag = np.linalg.norm(field_px, axis=-1)
        self.kappa = 1e-3 * float(mag.max()) + 1e-12
        self.road_force = road_force_px if model.road_samples is not None else None

    def _external(
        self, poses: np.ndarray, field: np.ndarray, points: np.ndarray, mask: np.ndarray, step: float,
        kappa: float, weight: float, off_field_free: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Image stiffness K (n, 3, 3) and generalized force Σ JᵀF/σ² (n, 3) of points in a field.
        off_field_free: the field is used as it is (not normalized) and points where it is zero (on the
        road) add no stiffness either."""
        cfg, img = self.cfg, self.model.image
        n = poses.shape[0]
        m = img.m_per_px
        sigma2 = (cfg.sigma_px * m) ** 2
        q = transform_points(poses, points)  # (n, K, 2) world
        V = bilinear(field, world_to_pixel(img, q), outside=0.0)  # (n, K, 2) pixel axes
        if off_field_free:  # the road force already has its length (≤ 1 px)
            Vh = V
            mask = mask * (np.sum(V * V, axis=-1) > 1e-12)
        else:
            Vh = V / np.sqrt(np.sum(V * V, axis=-1, keepdims=True) + kappa**2)
        F = pixel_dir_to_world(img, Vh) * (step * cfg.snake_step_px * m) * mask[..., None]
        rq = q - poses[:, None, :2]
        perp = np.stack([-rq[..., 1], rq[..., 0]], axis=-1)
        w = weight * mask / sigma2
        K = np.zeros((n, 3, 3))
        K[:, 0, 0] = K[:, 1, 1] = w.sum(1)
        K[:, 0, 2] = K[:, 2, 0] = np.sum(w * perp[..., 0], 1)
        K[:, 1, 2] = K[:, 2, 1] = np.sum(w * perp[..., 1], 1)
        K[:, 2, 2] = np.sum(w * np.sum(perp * perp, -1), 1)
        f = np.zeros((n, 3))
        f[:, :2] = np.sum(w[..., None] * F, 1)
        if cfg.snake_torque:
            f[:, 2] = np.sum(w * np.sum(perp * F, -1), 1)
        return K, f

    def _step(self, poses: np.ndarray, step: float = 1.0) -> np.ndarray:
        n = poses.shape[0]
        # external: K and Σ JᵀF (facade points in the GVF, path points towards the road)
        K, f = self._external(poses, self.field, self.points, self.mask, step, self.kappa, 1.0)
        md = self.model
        if self.road_force is not None and md.road_samples is not None and md.road_mask is not None:
            rmask = np.broadcast_to(md.road_mask[:, None], md.road_samples.shape[:2])
            Kr, fr = self._external(
                poses, self.road_force, md.road_samples, rmask, step, 1e-3, md.road_weight,
                off_field_free=True,
            )
            K, f = K + Kr, f + fr
        K[:, [0, 1, 2], [0, 1, 2]] += 1e-9
        # internal: ε·E_M and C, Gauss–Newton blocks
        H = np.zeros((n, n, 3, 3))
        g = np.zeros((n, 3))
        idx = np.arange(n)
        H[idx, idx] = K
        if n > 1:
            rel, Ja, Jb = _pair_jacobians(poses[:-1], poses[1:])
            r = rel - self.model.rel_bar
            r[:, 2] = wrap_angle(r[:, 2])
            _accumulate(H, g, idx[:-1], idx[1:], r, Ja, Jb, self.model.info, 2.0 * self.model.epsilon)
        li = self.model.loop_idx
        if li.shape[0]:
            rel, Ja, Jb = _pair_jacobians(poses[li[:, 0]], poses[li[:, 1]])
            r = rel - self.model.loop_rel
            r[:, 2] = wrap_angle(r[:, 2])
            inlier = np.sum(r * r * self.model.loop_info, axis=1) < self.model.loop_cap
            W = np.diag(self.model.loop_info)[None] * inlier[:, None, None]
            _accumulate(H, g, li[:, 0], li[:, 1], r, Ja, Jb, W, 2.0)
        if self.model.start_pose is not None and self.model.start_info is not None:
            d0 = poses[0] - self.model.start_pose
            d0[2] = wrap_angle(d0[2])
            H[0, 0] += 2.0 * np.diag(self.model.start_info)
            g[0] += 2.0 * self.model.start_info * d0
        A = sp.csr_matrix(H.transpose(0, 2, 1, 3).reshape(3 * n, 3 * n))
        rhs = f.reshape(-1) - g.reshape(-1)
        return np.asarray(spsolve(A.tocsc(), rhs)).reshape(n, 3)

    def run(self, poses: np.ndarray) -> SnakeResult:
        cfg = self.cfg
        poses = np.array(poses, dtype=float)
        E = float(self.model.total(poses))
        energies = [E]
        tol_m = cfg.snake_tol_px * self.model.image.m_per_px
        rad = np.sqrt(
            np.sum(np.sum(self.points**2, -1) * self.mask, 1) / np.maximum(self.mask.sum(1), 1) + 1.0
        )
        step = 1.0
        it = 0
        while it < cfg.snake_iterations:
            it += 1
            accepted = False
            trial_step = step
            for _ in range(4):  # backtracking within the iteration
                delta = self._step(poses, trial_step)
                trial = poses + delta
                trial[:, 2] = wrap_angle(trial[:, 2])
                Et = float(self.model.total(trial))
                if np.isfinite(Et) and Et < E:
                    accepted = True
                    break
                trial_step *= 0.5
            move = float(np.max(np.hypot(delta[:, 0], delta[:, 1]) + np.abs(delta[:, 2]) * rad))
            if accepted:
                poses, E = trial, Et
                energies.append(E)
            else:
                step *= 0.5  # the forces balance within this step: continue with smaller ones
            if (accepted and move < tol_m) or step * cfg.snake_step_px < cfg.snake_tol_px:
                log.info("snake: balance after %d iterations (E=%.3f)", it, E)
                break
        return SnakeResult(poses, np.array(energies), it)
