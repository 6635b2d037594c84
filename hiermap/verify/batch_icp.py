"""Batched brute-force 2D point-to-point ICP (Besl & McKay 1992; closed-form 2D fit of Arun et al. 1987).

B registration problems (one source scan against several stored scans, from several initial poses)
run together in numpy. Points are complex numbers z = x + iy, so a rigid motion is z' = r·z + t with
|r| = 1. Each iteration computes all source-to-target squared distances (B, m, k) with one batched
matrix product (|z−w|² = |z|² + |w|² − 2⟨z, w⟩), pairs each source point with its nearest target
point, keeps pairs nearer than `max_corr_m`, and solves every problem's rigid update in closed form:
on centred pairs a, b the rotation is arg Σ conj(a)·b (the 2D case of Arun et al.), the translation
maps the centroids. For verification's small scans (m ≤ 60 source, k ≤ 180 target points) one
iteration of all B problems costs about what one cKDTree query of one problem does.

After the last iteration each problem reports its inlier ratio (source points within `inlier_m` of a
target point) and the RMS of those inliers; `hiermap.verify.register` turns them into the score.
"""

from __future__ import annotations

import numpy as np

FAR_M = 1e6  # coordinate of padding target points (never within any gate)


def pad_targets(targets: list[np.ndarray], fill: float = FAR_M) -> np.ndarray:
    """(B, k_max, 2) float64: the targets (k_i, 2) metres stacked, short ones padded with `fill`
    (far points; use 0 to pad normals)."""
    k = max([1] + [len(t) for t in targets])
    out = np.full((len(targets), k, 2), fill)
    for i, t in enumerate(targets):
        out[i, : len(t)] = t
    return out


def icp_batch(src: np.ndarray, tgt: np.ndarray, pose0: np.ndarray, n_iter: int, max_corr_m: float,
              inlier_m: float, tgt_normals: np.ndarray | None = None, tol_m: float = 1e-3,
              tol_rad: float = 1e-4, prune_after: int = 0, prune_keep: float = 0.0,
              final_tgt: np.ndarray | None = None, final_normals: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Align src (m, 2) to each of tgt (B, k, 2) (padded with `pad_targets`), metres.

    pose0: (B, 3) initial x_m, y_m, theta_rad of the source frame in each target frame.
    tgt_normals: (B, k, 2) unit normals of the target points (zero rows: no normal) switch the update
    to point-to-plane (Chen & Medioni 1992: minimise Σ (n·(R p + t − q))², linearised in the angle,
    solved per problem as a damped 3×3 system); it converges in a few iterations and does not suffer
    from the two scans sampling a wall at different points. None: point-to-point (closed form).
    Stops early when every problem's last update is below tol_m and tol_rad.
    Returns pose (B, 3) after at most `n_iter` iterations, inlier ratio (B,) (source points within inlier_m of
    a target point) and inlier RMS (B,) metres (point-to-plane distance when normals are given and
    valid; inf when a problem has no inlier). A problem with < 3 pairs inside the gate keeps its pose.
    prune_after > 0: after that many iterations, problems whose inlier ratio is below prune_keep × the
    best problem's stop there (they report that pose, ratio and RMS) and only the others iterate on: a
    clearly losing start rarely overtakes the leaders in the remaining iterations.
    final_tgt (B, k', 2), final_normals (B, k', 2): the iterations align to tgt (e.g. thinned targets,
    cheaper) but the reported inlier ratio and RMS are measured against these (the full targets)."""
    m = src.shape[0]
    B = tgt.shape[0]
    near = NearestTarget(tgt, m)
    nz_all = None
    if tgt_normals is not None:
        nz_all = tgt_normals[:, :, 0] + 1j * tgt_normals[:, :, 1]  # (B, k)
    nz = None if nz_all is None else nz_all.reshape(-1)
    zs = src[:, 0] + 1j * src[:, 1]
    rot = np.exp(1j * np.asarray(pose0[:, 2], np.float64))
    trans = pose0[:, 0] + 1j * pose0[:, 1]
    out_rot, out_trans = rot.copy(), trans.copy()
    out_ratio, out_rms = np.zeros(B), np.full(B, np.inf)
    alive = np.arange(B)
    gate2 = max_corr_m * max_corr_m
    for it in range(n_iter):
        moved = rot[:, None] * zs[None, :] + trans[:, None]
        dst, d2, flat = near(moved)
        if prune_after > 0 and it == prune_after and len(alive) > 1:
            ratio, rms = _stats(moved, dst, d2, flat, nz, inlier_m)
            keep = ratio >= prune_keep * ratio.max()
            if not keep.all():
                drop = alive[~keep]
                out_rot[drop], out_trans[drop] = rot[~keep], trans[~keep]
                out_ratio[drop], out_rms[drop] = ratio[~keep], rms[~keep]
                alive, rot, trans = alive[keep], rot[keep], trans[keep]
                moved, dst, d2 = moved[keep], dst[keep], d2[keep]
                near = NearestTarget(tgt[alive], m)
                if nz_all is not None:
                    nz = nz_all[alive].reshape(-1)
                flat = near.base + (flat[keep] % tgt.shape[1])
        w = (d2 <= gate2).astype(np.float64)
        if nz is not None:
            nrm = nz[flat]
            w *= np.abs(nrm) > 0.5
            r, t = _plane_step(moved, dst, nrm, w)
        else:
            r, t = _point_step(moved, dst, w)
        rot, trans = r * rot, r * trans + t
        if np.all(np.abs(t) < tol_m) and np.all(np.abs(np.angle(r)) < tol_rad):
            break  # every problem has converged (deterministic: depends on the data only)
    moved = rot[:, None] * zs[None, :] + trans[:, None]
    if final_tgt is not None:
        near = NearestTarget(final_tgt[alive], m)
        nz = None if final_normals is None else (final_normals[alive, :, 0]
                                                 + 1j * final_normals[alive, :, 1]).reshape(-1)
    dst, d2, flat = near(moved)
    out_ratio[alive], out_rms[alive] = _stats(moved, dst, d2, flat, nz, inlier_m)
    out_rot[alive], out_trans[alive] = rot, trans
    pose = np.column_stack([out_trans.real, out_trans.imag, np.angle(out_rot)])
    return pose, out_ratio, out_rms


def _stats(moved: np.ndarray, dst: np.ndarray, d2: np.ndarray, flat: np.ndarray, nz: np.ndarray | None,
           inlier_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Inlier ratio (B,) and inlier RMS (B,) metres (point-to-plane where a normal exists; inf: no
    inlier) of the moved points (B, m) paired with their nearest targets dst, squared distances d2."""
    m = moved.shape[1]
    inl = d2 <= inlier_m * inlier_m
    if nz is not None:
        nrm = nz[flat]
        plane = (np.conj(nrm) * (dst - moved)).real ** 2
        d2 = np.where(np.abs(nrm) > 0.5, plane, d2)
    cnt = inl.sum(axis=1)
    ratio = cnt / max(m, 1)
    rms = np.where(cnt > 0, np.sqrt(np.where(inl, d2, 0.0).sum(axis=1) / np.maximum(cnt, 1)), np.inf)
    return ratio, rms


def _point_step(moved: np.ndarray, dst: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form rigid update (r (B,) unit complex, t (B,) complex) of weighted pairs (B, m)."""
    n = w.sum(axis=1)
    ok = n >= 3
    nw = np.maximum(n, 1.0)
    cs = (w * moved).sum(axis=1) / nw
    cd = (w * dst).sum(axis=1) / nw
    h = (w * np.conj(moved - cs[:, None]) * (dst - cd[:, None])).sum(axis=1)
    mag = np.abs(h)
    r = np.where(ok & (mag > 0), h / np.where(mag > 0, mag, 1.0), 1.0)
    return r, np.where(ok, cd - r * cs, 0.0)


def _plane_step(moved: np.ndarray, dst: np.ndarray, nrm: np.ndarray, w: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """Linearised point-to-plane update about the weighted centroid c of the moved points:
    p' = c + e^{iθ}(p − c) + t, rows [n_x, n_y, n·perp(p − c)] · [t_x, t_y, θ] = n·(q − p)."""
    n = w.sum(axis=1)
    ok = n >= 3
    cs = (w * moved).sum(axis=1) / np.maximum(n, 1.0)
    a = moved - cs[:, None]
    M = np.stack([nrm.real, nrm.imag, nrm.imag * a.real - nrm.real * a.imag,
                  (np.conj(nrm) * (dst - moved)).real], axis=1)  # (B, 4, m): J columns and residual
    HG = np.matmul(M * w[:, None, :], M.transpose(0, 2, 1))  # (B, 4, 4): [JᵀWJ | JᵀWr]
    H, g = HG[:, :3, :3], HG[:, :3, 3]
    H += (1e-6 * (H[:, 0, 0] + H[:, 1, 1] + H[:, 2, 2]) + 1e-9)[:, None, None] * np.eye(3)
    x = np.linalg.solve(H, g[:, :, None])[:, :, 0]
    x = np.where(ok[:, None], x, 0.0)
    r = np.exp(1j * x[:, 2])
    return r, cs * (1.0 - r) + x[:, 0] + 1j * x[:, 1]


class NearestTarget:
    """Nearest target point of each moved source point, for B problems of m source points.

    The search ranks |w|² − 2⟨z, w⟩ (the |z|² term is constant per source point) as one float32
    batched product [−2x, −2y, 1] · [wx; wy; |w|²] into a reused (B, m, k) buffer (fresh large
    temporaries cost more than the arithmetic at these sizes); the chosen pair's distance is then
    recomputed exactly in float64."""

    def __init__(self, tgt: np.ndarray, m: int) -> None:
        B, k = tgt.shape[0], tgt.shape[1]
        self.zt = (tgt[:, :, 0] + 1j * tgt[:, :, 1]).reshape(-1)  # (B*k,)
        self.rhs = np.empty((B, 3, k), np.float32)
        self.rhs[:, 0], self.rhs[:, 1] = tgt[:, :, 0], tgt[:, :, 1]
        self.rhs[:, 2] = np.einsum("bki,bki->bk", tgt, tgt)
        self.lhs = np.ones((B, m, 3), np.float32)
        self.buf = np.empty((B, m, k), np.float32)
        self.base = (np.arange(B) * k)[:, None]

    def __call__(self, moved: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """moved: (B, m) complex. Returns the nearest target points (B, m) complex, d² (B, m) m² and
        their flat indices (B, m) into the (B*k,) stacked targets."""
        self.lhs[:, :, 0] = -2.0 * moved.real
        self.lhs[:, :, 1] = -2.0 * moved.imag
        np.matmul(self.lhs, self.rhs, out=self.buf)
        flat = self.base + np.argmin(self.buf, axis=2)
        dst = self.zt[flat]
        diff = moved - dst
        return dst, diff.real ** 2 + diff.imag ** 2, flat
