"""Point-to-point ICP in 2D (Besl & McKay, PAMI 1992) with a scipy cKDTree, used to verify loop
candidates the way 2D loop closing is done in practice.

Each iteration pairs every source point with its nearest target point, drops pairs farther than
`max_corr_m`, and solves the rigid 2D transform in closed form (Arun et al. 1987, 2D closed form).
The result reports the inlier ratio (fraction of source points within `inlier_m` of the target after
convergence) and the RMS residual of those inliers; the verification score is
`inlier_ratio / max(rms_m, rms_floor_m)`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class IcpResult:
    """T: (3, 3) homogeneous transform mapping source points onto the target."""

    T: np.ndarray
    inlier_ratio: float
    rms_m: float
    iterations: int


def _rigid_fit(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """(3, 3) least-squares rigid transform mapping src (m, 2) onto dst (m, 2).

    Closed form of the 2D case of Arun et al. (1987): on centred points, the rotation angle is
    atan2(Σ (x_s y_d − y_s x_d), Σ (x_s x_d + y_s y_d)); the translation maps the centroids."""
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - cs, dst - cd
    cross = np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    dot = np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])
    theta = np.arctan2(cross, dot)
    c, s = np.cos(theta), np.sin(theta)
    R = np.array([[c, -s], [s, c]])
    T = np.eye(3)
    T[:2, :2] = R
    T[:2, 2] = cd - R @ cs
    return T


def se2(x_m: float, y_m: float, theta_rad: float) -> np.ndarray:
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return np.array([[c, -s, x_m], [s, c, y_m], [0.0, 0.0, 1.0]])


def icp(
    src: np.ndarray,
    tree: cKDTree,
    target: np.ndarray,
    T0: np.ndarray | None = None,
    max_iter: int = 30,
    max_corr_m: float = 1.0,
    inlier_m: float = 0.2,
    tol_m: float = 1e-4,
) -> IcpResult:
    """Align source points src (m, 2) to target (k, 2) (whose cKDTree is `tree`), from guess T0."""
    T = np.eye(3) if T0 is None else T0.copy()
    if len(src) < 3 or len(target) < 3:
        return IcpResult(T, 0.0, float("inf"), 0)
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007
        moved = src @ T[:2, :2].T + T[:2, 2]
        d, idx = tree.query(moved, distance_upper_bound=max_corr_m)
        ok = np.isfinite(d)
        if ok.sum() < 3:
            break
        dT = _rigid_fit(moved[ok], target[idx[ok]])
        T = dT @ T
        if np.hypot(*dT[:2, 2]) < tol_m and abs(np.arctan2(dT[1, 0], dT[0, 0])) < tol_m:
            break
    moved = src @ T[:2, :2].T + T[:2, 2]
    d, _ = tree.query(moved, distance_upper_bound=inlier_m)
    ok = np.isfinite(d)
    ratio = float(ok.mean())
    rms = float(np.sqrt(np.mean(d[ok] ** 2))) if ok.any() else float("inf")
    return IcpResult(T, ratio, rms, it)
