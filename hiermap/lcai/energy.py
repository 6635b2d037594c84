"""The LCAI energy E = E_ext + ε·E_M + C (thesis eq 4.19–4.29, 4.33–4.36), vectorized over a population.

* E_ext = Σ_s f(L(s), M_s): N_p points sampled (with replacement, once, seeded) from each submap
  cloud are projected into the image; each contributes the mixture cost
  −log((1−ρ)·exp(−d²/2σ_p²) + ρ) of its distance d (pixels) to the nearest image edge.
  **Decision:** eq 4.36 as printed puts the sum over points inside one exponential, so a single bad
  point sends the submap to the outlier floor; we apply the Gaussian + uniform mixture of eq 4.34 per
  sampled point (independent residuals, the robust form).
* E_M = Σ_s r_sᵀ P_s⁻¹ r_s with r_s = (⊖L(s−1) ⊕ L(s)) − x̄_s, heading wrapped (eq 4.22).
* C = w Σ_loops ‖(⊖L(i) ⊕ L(j)) − z_ij‖²_Σ: every confirmed loop pair (i, j) asks the relative pose
  of the two submap origins to equal the relation z_ij the loop implies (eq 4.28 generalized; with
  z = 0 it is the thesis's "submap m coincides with submap 1"). Σ = diag(σ_l², σ_l², σ_r²).
  **Decision:** C also holds an optional prior on L(0) around the known start (the pose-graph peers
  have the same prior); `start_sigma_m = 0` leaves L(0) free as in the thesis.
  **Decision (robust loops):** each loop's term is capped at w·loop_trunc² (a truncated quadratic,
  the loop analogue of the outlier floor of eq 4.34), so a wrong loop relation cannot outweigh the
  image; the snake gives a loop beyond the cap zero weight.
* **Extension (switchable):** E_road, the on-road likelihood of the vehicle's own path (`road.py`),
  is added to E_ext when `road_cost` is set (roadmaps with a known legend).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hiermap.lcai.image import bilinear, nearest, world_to_pixel
from hiermap.se2 import relative, transform_points, unchain, wrap_angle
from hiermap.types import GeoImage


@dataclass
class EnergyModel:
    """Precomputed pieces of the energy for one problem.

    samples: (n, N_p, 2) local-frame points per submap; sample_mask: (n,) submaps that have points;
    cost: (H, W) float32 match-cost image; rel_bar: (n-1, 3); info: (n-1, 3, 3) P_s⁻¹;
    loop_idx: (m, 2) submap indices; loop_rel: (m, 3) z_ij; loop_info: (3,) diagonal weights of C.
    """

    image: GeoImage
    cost: np.ndarray
    outside_cost: float
    samples: np.ndarray
    sample_mask: np.ndarray
    rel_bar: np.ndarray
    info: np.ndarray
    epsilon: float
    loop_idx: np.ndarray
    loop_rel: np.ndarray
    loop_info: np.ndarray
    loop_cap: float = np.inf
    start_pose: np.ndarray | None = None
    start_info: np.ndarray | None = None
    road_cost: np.ndarray | None = None  # (H, W) float32 on-road cost (road.py), None = no road term
    road_samples: np.ndarray | None = None  # (n, K, 2) local path points
    road_mask: np.ndarray | None = None  # (n,)
    road_weight: float = 1.0
    road_force: np.ndarray | None = None  # (H, W, 2) unit force towards the road, pixel axes (snake)

    def external(self, poses: np.ndarray, exact: bool = True) -> np.ndarray:
        """E_ext for poses (..., n, 3) -> (...). exact: bilinear cost, else nearest pixel (GA)."""
        pts = transform_points(poses, self.samples)
        uv = world_to_pixel(self.image, pts)
        if exact:
            c = bilinear(self.cost, uv, outside=self.outside_cost)
        else:
            c = nearest(self.cost, uv, outside=self.outside_cost)
        return np.sum(c.sum(axis=-1) * self.sample_mask, axis=-1) + self.road(poses, exact)

    def road(self, poses: np.ndarray, exact: bool = True) -> np.ndarray:
        """E_road (road.py) for poses (..., n, 3) -> (...); zero without a road term."""
        if self.road_cost is None or self.road_samples is None or self.road_mask is None:
            return np.zeros(poses.shape[:-2])
        uv = world_to_pixel(self.image, transform_points(poses, self.road_samples))
        look = bilinear if exact else nearest
        c = look(self.road_cost, uv, outside=self.outside_cost)
        return self.road_weight * np.sum(c.sum(axis=-1) * self.road_mask, axis=-1)

    def submap_road(self, s: int, poses_s: np.ndarray) -> np.ndarray:
        """E_road of submap s alone at candidate poses (..., 3) -> (...) (nearest pixel; GA init)."""
        if self.road_cost is None or self.road_samples is None or self.road_mask is None:
            return np.zeros(poses_s.shape[:-1])
        uv = world_to_pixel(self.image, transform_points(poses_s, self.road_samples[s]))
        c = nearest(self.road_cost, uv, outside=self.outside_cost)
        return self.road_weight * c.sum(axis=-1) * self.road_mask[s]

    def per_submap_external(self, poses: np.ndarray) -> np.ndarray:
        """f(L(s), M_s) for poses (n, 3) -> (n,)."""
        pts = transform_points(poses, self.samples)
        c = bilinear(self.cost, world_to_pixel(self.image, pts), outside=self.outside_cost)
        return c.sum(axis=-1) * self.sample_mask

    def mapping(self, poses: np.ndarray) -> np.ndarray:
        """E_M (eq 4.22) for poses (..., n, 3) -> (...)."""
        return self.mapping_from_rel(unchain(poses))

    def mapping_from_rel(self, rel: np.ndarray) -> np.ndarray:
        """E_M for relative transforms (..., n-1, 3) -> (...)."""
        r = rel - self.rel_bar
        r[..., 2] = wrap_angle(r[..., 2])
        return np.einsum("...si,sij,...sj->...", r, self.info, r)

    def loop(self, poses: np.ndarray) -> np.ndarray:
        """C (eq 4.28 generalized) for poses (..., n, 3) -> (...)."""
        if self.loop_idx.shape[0] == 0:
            return np.zeros(poses.shape[:-2])
        a = poses[..., self.loop_idx[:, 0], :]
        b = poses[..., self.loop_idx[:, 1], :]
        d = relative(a, b) - self.loop_rel
        d[..., 2] = wrap_angle(d[..., 2])
        per_loop = np.sum(d * d * self.loop_info, axis=-1)
        return np.sum(np.minimum(per_loop, self.loop_cap), axis=-1)

    def start(self, poses: np.ndarray) -> np.ndarray:
        """Prior on L(0) around the known start (part of C; zero when no start prior is set)."""
        if self.start_pose is None or self.start_info is None:
            return np.zeros(poses.shape[:-2])
        d = poses[..., 0, :] - self.start_pose
        d[..., 2] = wrap_angle(d[..., 2])
        return np.sum(d * d * self.start_info, axis=-1)

    def total(self, poses: np.ndarray, exact: bool = True) -> np.ndarray:
        """E = E_ext + ε·E_M + C for poses (..., n, 3) -> (...)."""
        return (
            self.external(poses, exact)
            + self.epsilon * self.mapping(poses)
            + self.loop(poses)
            + self.start(poses)
        )

    def parts(self, poses: np.ndarray) -> dict[str, float]:
        """The three terms and the total for one configuration (n, 3)."""
        e_ext = float(self.external(poses))
        e_m = float(self.mapping(poses))
        c = float(self.loop(poses) + self.start(poses))
        out = {"E": e_ext + self.epsilon * e_m + c, "E_ext": e_ext, "E_M": e_m, "C": c}
        if self.road_cost is not None:
            out["E_road"] = float(self.road(poses))  # included in E_ext
        return out


def sample_clouds(clouds: list[np.ndarray], n_points: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """N_p points per submap, with replacement (eq 4.36) -> (n, N_p, 2) and (n,) mask of non-empty."""
    rng = np.random.default_rng(seed)
    out = np.zeros((len(clouds), n_points, 2))
    mask = np.zeros(len(clouds))
    for s, c in enumerate(clouds):
        if c.shape[0] > 0:
            out[s] = c[rng.integers(0, c.shape[0], n_points)]
            mask[s] = 1.0
    return out, mask
