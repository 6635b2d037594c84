"""Geometric multigrid for the GVF steady state (thesis eq 4.41; Xu & Prince 1998).

The operator is A = diag(c) + μL on an (H, W) pixel grid: c = |∇f|² per pixel (it varies by orders of
magnitude between edges and flat regions, and is 0 far from edges), L the 5-point grid Laplacian with
replicated borders (Neumann), μ > 0. A is symmetric positive definite as soon as some c > 0.

Hierarchy (vertex-centred, any H and W): coarse node j sits on fine node 2j, so a dimension n
coarsens to (n + 1) // 2. Prolongation P = P_rows ⊗ P_cols, each 1-D factor linear interpolation
(an even-length dimension's last node copies its only coarse neighbour). Coarse operators are
Galerkin, A_c = PᵀAP: the jumping coefficient c is then averaged exactly as the energy it stands
for (PᵀdiagcP), with no ad-hoc choice of how to average |∇f|² across an edge; coarse stencils are
9-point. Restriction is Pᵀ (full weighting up to a factor 4 that Galerkin absorbs).

The solver is conjugate gradients preconditioned by one V-cycle: forward Gauss–Seidel sweeps before
the coarse correction, as many backward ones after (pyamg's compiled kernel), so the preconditioner
is symmetric. One sweep each side on the finest level, two on the coarser ones (cheap there; 5 CG
iterations instead of 6 at 512², tol 10⁻⁵). Without pyamg: two damped-Jacobi sweeps each side
(scipy only). The coarsest level (≤ `coarse_size` = 64 unknowns: small enough that LAPACK starts
no threads on the shared machine, which a 256-unknown level did) is solved by dense Cholesky.
The set-up is a few sparse products, with no algebraic coarsening, which is where pyamg's
Ruge–Stüben set-up spent 0.7 s at 512².
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.sparse as sp
from scipy.linalg import cho_factor, cho_solve

from hiermap.lcai.config import LcaiError

log = logging.getLogger(__name__)


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    # einsum's own loop: a BLAS ddot may spin many threads on a shared machine (16 ms per call here)
    return float(np.einsum("i,i->", a, b))


def interpolation_1d(n: int) -> sp.csr_matrix:
    """Linear interpolation (n, (n + 1) // 2) from coarse nodes at even fine indices."""
    nc = (n + 1) // 2
    i = np.arange(n)
    left = i // 2
    odd = (i % 2 == 1) & ((i + 1) // 2 < nc)  # odd nodes with two coarse neighbours
    rows = np.concatenate([i, i[odd]])
    cols = np.concatenate([left, left[odd] + 1])
    vals = np.concatenate([np.where(odd, 0.5, 1.0), np.full(int(odd.sum()), 0.5)])
    return sp.csr_matrix((vals, (rows, cols)), shape=(n, nc))


def grid_operator(c: np.ndarray, mu: float) -> sp.csr_matrix:
    """diag(c) + μL for c (H, W) ≥ 0; L the 5-point Laplacian with replicated borders, row-major.

    Built as CSR directly (columns sorted per row): O(H·W) numpy, no DIA conversion."""
    h, w = c.shape
    n = h * w
    j = np.arange(n, dtype=np.int32)
    col = j % w
    has = np.stack([j >= w, col > 0, np.ones(n, bool), col < w - 1, j < n - w], axis=1)  # N, W, ·, E, S
    cols = j[:, None] + np.array([-w, -1, 0, 1, w], dtype=np.int32)[None, :]
    vals = np.full((n, 5), -float(mu))
    vals[:, 2] = c.reshape(-1) + mu * (has.sum(axis=1) - 1)
    indptr = np.zeros(n + 1, dtype=np.int32)
    np.cumsum(has.sum(axis=1), out=indptr[1:])
    A = sp.csr_matrix((vals[has], cols[has], indptr), shape=(n, n))
    A.has_sorted_indices = True
    return A


class GridMultigrid:
    """Galerkin geometric multigrid hierarchy of an SPD grid operator A (H·W, H·W) on shape (H, W)."""

    def __init__(self, A: sp.csr_matrix, shape: tuple[int, int], coarse_size: int = 64,
                 smoother: str = "auto") -> None:
        h, w = shape
        if A.shape != (h * w, h * w):
            raise LcaiError(f"multigrid: A.shape={A.shape} does not match grid shape {shape}")
        if smoother == "auto":
            try:
                import pyamg  # noqa: F401

                smoother = "gauss_seidel"
            except ImportError:
                smoother = "jacobi"
        if smoother not in ("gauss_seidel", "jacobi"):
            raise LcaiError(f"multigrid: smoother={smoother!r}; use 'gauss_seidel', 'jacobi' or 'auto'")
        self.smoother = smoother
        self.A: list[sp.csr_matrix] = [A.tocsr()]
        self.P: list[sp.csr_matrix] = []
        self.R: list[sp.csr_matrix] = []
        self.shapes = [(h, w)]
        while h * w > coarse_size and (h > 1 or w > 1):
            P = sp.kron(interpolation_1d(h), interpolation_1d(w), format="csr")
            R = P.T.tocsr()
            self.P.append(P)
            self.R.append(R)
            self.A.append((R @ (self.A[-1] @ P)).tocsr())
            h, w = (h + 1) // 2, (w + 1) // 2
            self.shapes.append((h, w))
        self.dinv = [1.0 / a.diagonal() for a in self.A]
        coarse = self.A[-1].toarray()
        eig = np.linalg.eigvalsh(coarse)  # ≤ coarse_size unknowns: cheap; a singular A shows here
        if not eig[0] > 1e-12 * max(eig[-1], 1e-300):
            raise LcaiError("multigrid: the operator is not positive definite (coarsest eigenvalue "
                            f"{eig[0]:.2e}); the coefficient c must be ≥ 0 and > 0 somewhere")
        self._coarse = cho_factor(coarse)

    def _smooth(self, lvl: int, x: np.ndarray, b: np.ndarray, sweep: str) -> None:
        A = self.A[lvl]
        if self.smoother == "gauss_seidel":
            from pyamg.relaxation.relaxation import gauss_seidel

            gauss_seidel(A, x, b, sweep=sweep, iterations=1 if lvl == 0 else 2)
        else:
            for _ in range(2):
                x += (2.0 / 3.0) * self.dinv[lvl] * (b - A @ x)

    def vcycle(self, b: np.ndarray, lvl: int = 0) -> np.ndarray:
        """One V-cycle from x = 0: an approximation of A⁻¹b (a symmetric linear operator on b)."""
        if lvl == len(self.A) - 1:
            return cho_solve(self._coarse, b)
        A = self.A[lvl]
        x = np.zeros_like(b)
        self._smooth(lvl, x, b, "forward")
        x += self.P[lvl] @ self.vcycle(self.R[lvl] @ (b - A @ x), lvl + 1)
        self._smooth(lvl, x, b, "backward")
        return x

    def solve(self, b: np.ndarray, tol: float = 1e-5, maxiter: int = 100) -> tuple[np.ndarray, int, float]:
        """Solve A x = b (N,) by V-cycle-preconditioned CG to ‖b − Ax‖ ≤ tol·‖b‖.

        Returns (x (N,), iterations, relative residual). Raises LcaiError if not converged."""
        A = self.A[0]
        x = np.zeros_like(b)
        r = b.copy()
        bnorm = np.sqrt(_dot(b, b))
        if bnorm == 0:
            return x, 0, 0.0
        z = self.vcycle(r)
        p = z.copy()
        rz = _dot(r, z)
        for it in range(1, maxiter + 1):
            Ap = A @ p
            alpha = rz / _dot(p, Ap)
            x += alpha * p
            r -= alpha * Ap
            rel = np.sqrt(_dot(r, r)) / bnorm
            if rel <= tol:
                return x, it, rel
            z = self.vcycle(r)
            rz_new = _dot(r, z)
            p = z + (rz_new / rz) * p
            rz = rz_new
        raise LcaiError(f"multigrid: CG did not reach tol={tol:g} in maxiter={maxiter} iterations "
                        f"(relative residual {rel:.2e}); use gvf_solver='splu'")
