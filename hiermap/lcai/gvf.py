"""Gradient Vector Flow field V of an edge map f (Xu & Prince 1998; thesis eq 4.41, §4.4.1).

V = (v_x, v_y) minimises ∬ μ|∇V|² + |∇f|²|V − ∇f|², whose Euler–Lagrange steady state is
μ∇²V − |∇f|²(V − ∇f) = 0 (Neumann boundary). Two solvers of the same discrete problem:

* `gvf_explicit`: the thesis's (and Xu & Prince's) explicit time iteration
  V ← V + Δt(μ∇²V − |∇f|²(V − ∇f)), `iterations` steps, vectorized numpy.
* `gvf_sparse`: the steady state directly, (diag|∇f|² + μL) V = |∇f|²∇f with L the grid graph
  Laplacian (the same 5-point stencil with replicated borders). Both components share the matrix.
  Methods: "gmg" (default; geometric multigrid-preconditioned CG, `hiermap.lcai.multigrid`),
  "amg" (CG preconditioned by pyamg's Ruge–Stüben hierarchy, the previous default) and "splu"
  (SuperLU direct, the reference).

Field units: pixels⁻¹ of f (f in [0, 1]); component order (v_x, v_y) = (d/du, d/dv), u = column.
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.sparse as sp

from hiermap.lcai.config import LcaiError
from hiermap.lcai.multigrid import GridMultigrid, grid_operator

log = logging.getLogger(__name__)


SPARSE_METHODS = ("auto", "gmg", "amg", "splu")


def _check(f: np.ndarray, mu: float) -> np.ndarray:
    """Validate the edge map f (H, W) and μ at the boundary; return f as float64."""
    arr = np.asarray(f)
    if arr.ndim != 2 or min(arr.shape) < 2:
        raise LcaiError(f"gvf: edge map f has shape {arr.shape}; it must be 2-D (H, W) with H, W ≥ 2")
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise LcaiError(f"gvf: edge map f has dtype {arr.dtype}; pass a real (float) array in [0, 1]")
    arr = arr.astype(np.float64, copy=False)
    if not np.all(np.isfinite(arr)):
        raise LcaiError(f"gvf: edge map f has {int(np.sum(~np.isfinite(arr)))} non-finite values; "
                        "replace NaN/inf (e.g. np.nan_to_num) before computing the GVF")
    if not (np.isfinite(mu) and mu > 0):
        raise LcaiError(f"gvf: mu={mu!r}; μ of eq 4.41 must be a finite number > 0 (thesis 0.2)")
    return arr


def _grad(f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    fv, fu = np.gradient(np.asarray(f, dtype=np.float64))
    return fu, fv


def _laplacian(a: np.ndarray) -> np.ndarray:
    p = np.pad(a, 1, mode="edge")
    return p[:-2, 1:-1] + p[2:, 1:-1] + p[1:-1, :-2] + p[1:-1, 2:] - 4.0 * a


def gvf_explicit(f: np.ndarray, mu: float = 0.2, iterations: int = 160, dt: float = 1.0) -> np.ndarray:
    """Explicit GVF iteration on f (H, W) -> V (H, W, 2) float64. Stable for μ·dt ≤ 0.25."""
    f = _check(f, mu)
    if mu * dt > 0.25:
        raise LcaiError(f"gvf: mu*dt={mu * dt:g} > 0.25 is unstable; lower dt or mu")
    fu, fv = _grad(f)
    b = fu * fu + fv * fv
    cu, cv = b * fu, b * fv
    u, v = fu.copy(), fv.copy()
    for _ in range(int(iterations)):
        u += dt * (mu * _laplacian(u) - b * u + cu)
        v += dt * (mu * _laplacian(v) - b * v + cv)
    return np.stack([u, v], axis=-1)


def _grid_laplacian(h: int, w: int) -> sp.csr_matrix:
    def path(n: int) -> sp.csr_matrix:
        main = np.full(n, 2.0)
        main[0] = main[-1] = 1.0
        if n == 1:
            main[:] = 0.0
        off = -np.ones(n - 1)
        return sp.diags([off, main, off], [-1, 0, 1], format="csr")

    return (sp.kron(sp.identity(h), path(w)) + sp.kron(path(h), sp.identity(w))).tocsr()


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    # einsum's own loop: a BLAS ddot may spin many threads on a shared machine (16 ms per call here)
    return float(np.einsum("i,i->", a, b))


def _vcycle(ml, lvl: int, b: np.ndarray) -> np.ndarray:
    levels = ml.levels
    if lvl == len(levels) - 1:
        return np.asarray(ml.coarse_solver(levels[lvl].A, b)).reshape(-1)
    L = levels[lvl]
    x = np.zeros_like(b)
    L.presmoother(L.A, x, b)
    x += L.P @ _vcycle(ml, lvl + 1, L.R @ (b - L.A @ x))
    L.postsmoother(L.A, x, b)
    return x


def _pcg(A: sp.csr_matrix, ml, b: np.ndarray, tol: float, maxiter: int = 100) -> np.ndarray:
    """Conjugate gradients preconditioned by one multigrid V-cycle of `ml` (pyamg hierarchy)."""
    x = np.zeros_like(b)
    r = b.copy()
    bnorm = np.sqrt(_dot(b, b))
    if bnorm == 0:
        return x
    z = _vcycle(ml, 0, r)
    p = z.copy()
    rz = _dot(r, z)
    for _ in range(maxiter):
        Ap = A @ p
        alpha = rz / _dot(p, Ap)
        x += alpha * p
        r -= alpha * Ap
        if np.sqrt(_dot(r, r)) <= tol * bnorm:
            break
        z = _vcycle(ml, 0, r)
        rz_new = _dot(r, z)
        p = z + (rz_new / rz) * p
        rz = rz_new
    return x


def gvf_sparse(f: np.ndarray, mu: float = 0.2, method: str = "auto", tol: float = 1e-5) -> np.ndarray:
    """Exact steady state of eq 4.41 on f (H, W) -> V (H, W, 2) float64.

    method: "gmg" (CG preconditioned by a geometric multigrid V-cycle, `hiermap.lcai.multigrid`),
    "amg" (CG preconditioned by a V-cycle of pyamg's classical Ruge–Stüben hierarchy), both to the
    relative residual `tol` per component; "splu" (SuperLU direct); "auto" = "gmg".
    """
    if method not in SPARSE_METHODS:
        raise LcaiError(f"gvf: method={method!r}; use one of {', '.join(SPARSE_METHODS)}")
    if not (np.isfinite(tol) and 0 < tol < 1):
        raise LcaiError(f"gvf: tol={tol!r}; the relative residual must be in (0, 1), e.g. 1e-5")
    f = _check(f, mu)
    h, w = f.shape
    fu, fv = _grad(f)
    c = fu * fu + fv * fv
    if not np.any(c > 0):
        raise LcaiError("gvf: the edge map is flat (|∇f| = 0 everywhere); the image has no edges")
    rhs = [(c * fu).reshape(-1), (c * fv).reshape(-1)]
    if method in ("auto", "gmg"):
        mg = GridMultigrid(grid_operator(c, mu), (h, w))
        sol = np.stack([mg.solve(r, tol)[0] for r in rhs], axis=1)
        return sol.reshape(h, w, 2)
    b = c.reshape(-1)
    A = (sp.diags(b) + mu * _grid_laplacian(h, w)).tocsr()
    if method == "amg":
        try:
            import pyamg
        except ImportError as exc:
            raise LcaiError("gvf: method='amg' needs pyamg (pip install pyamg); use 'gmg'") from exc

        ml = pyamg.ruge_stuben_solver(A, max_coarse=500, coarse_solver="splu")
        sol = np.stack([_pcg(A, ml, r, tol) for r in rhs], axis=1)
    else:
        from scipy.sparse.linalg import splu

        sol = splu(A.tocsc()).solve(np.stack(rhs, axis=1))
    return sol.reshape(h, w, 2)


def gvf(f: np.ndarray, mu: float = 0.2, solver: str = "sparse", iterations: int = 160) -> np.ndarray:
    """GVF of f (H, W) -> (H, W, 2) with the chosen solver: "sparse" = the exact steady state with the
    fastest exact method ("gmg"); "gmg", "amg", "splu" = that exact method; "explicit" = the thesis's
    iteration (`iterations` steps)."""
    if solver == "sparse":
        return gvf_sparse(f, mu)
    if solver in ("gmg", "amg", "splu"):
        return gvf_sparse(f, mu, solver)
    if solver == "explicit":
        return gvf_explicit(f, mu, iterations, dt=min(1.0, 0.25 / mu))
    raise LcaiError(f"gvf_solver={solver!r}; use 'sparse', 'gmg', 'amg', 'splu' or 'explicit'")
