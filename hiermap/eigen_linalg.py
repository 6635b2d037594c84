"""Dense linear algebra of the eigenspace rebuild (thesis §3.4, eq 3.10–3.11, 3.21): the λ leading
eigenpairs of the d×d scatter with deterministic signs, the packed upper triangles of the submaps'
scatters and their Frobenius products with UUᵀ, and the growing row buffers of the running sums
(`hiermap.eigenspace`).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg


def sign_fix(U: np.ndarray) -> np.ndarray:
    """Make each column's largest-magnitude entry positive (deterministic eigenvector signs)."""
    idx = np.argmax(np.abs(U), axis=0)
    signs = np.sign(U[idx, np.arange(U.shape[1])])
    signs[signs == 0] = 1.0
    return U * signs


EVD_MAX_DIM = 300  # up to this d the full divide-and-conquer eigh is faster than the top-λ subset


def top_eigh(C_lower: np.ndarray, lam: int) -> tuple[np.ndarray, np.ndarray]:
    """The λ largest eigenpairs of a symmetric (d, d) matrix, lower triangle read (Fortran order;
    overwritten): ascending eigenvalues (λ,), eigenvectors (d, λ). The subset driver (`evx`) spends
    most of its time on the tridiagonal's eigenvectors; divide and conquer (`evd`, all d) is faster
    while d is small (d = 180: 2.3 vs 3.9 ms; 361: 11.0 vs 10.8; docs/services.md § Performance).
    Exact to round-off; ties (fewer frames than λ) get a deterministic basis for a given d."""
    d = C_lower.shape[0]
    if d <= EVD_MAX_DIM:
        evals, U = scipy.linalg.eigh(C_lower, lower=True, overwrite_a=True, driver="evd")
        return evals[d - lam:], U[:, d - lam:]
    return scipy.linalg.eigh(C_lower, lower=True, overwrite_a=True, subset_by_index=[d - lam, d - 1],
                             driver="evx")


def leading_basis(C_lower: np.ndarray, n_components: int) -> tuple[np.ndarray, np.ndarray]:
    """The model's basis from a symmetric (d, d) matrix, lower triangle read (Fortran order;
    overwritten): eigenvalues (λ,) descending and clamped at 0, eigenvectors (d, λ) with
    `sign_fix` signs; when d < λ = n_components, padded with zero directions and eigenvalues."""
    d = C_lower.shape[0]
    lam = min(n_components, d)
    evals, U = top_eigh(C_lower, lam)
    order = np.argsort(evals)[::-1]
    U = sign_fix(U[:, order])
    evals = np.maximum(evals[order], 0.0)
    if lam < n_components:  # fewer beams than λ
        U = np.hstack([U, np.zeros((d, n_components - lam))])
        evals = np.concatenate([evals, np.zeros(n_components - lam)])
    return evals, U


def put_row(buf: np.ndarray, k: int, row: np.ndarray) -> np.ndarray:
    """Write row k of a growing (capacity, width) buffer, doubling the capacity when full.

    The new buffer comes from np.zeros (pages are mapped lazily), so a growth copies only the k rows
    in use instead of writing the whole doubled array (a 500-submap scatter is 130 MB).
    """
    if k == buf.shape[0]:
        grown = np.zeros((max(2 * k, 8), buf.shape[1]), buf.dtype)
        grown[:k] = buf[:k]
        buf = grown
    buf[k] = row
    return buf


class SymPacking:
    """Row-major packed upper triangle of symmetric (d, d) matrices: d(d+1)/2 entries, (i, j) with
    i ≤ j. `pack_centred` stores a submap's centred scatter M = S2 − f·m mᵀ; `frobenius_weights`
    turns P into the vector p with ⟨M, P⟩_F = packed(M) · p (off-diagonal entries doubled), so the
    spreads of every submap are one mat-vec (eq 3.21)."""

    def __init__(self, d: int) -> None:
        iu, ju = np.triu_indices(d)
        self.rows, self.cols = iu, ju
        self._flat_f = iu + ju * d  # (i, j) in a Fortran-ordered matrix's flat view
        self._flat_c = iu * d + ju  # and in a C-ordered one
        self._diag = np.flatnonzero(iu == ju)

    @property
    def size(self) -> int:
        return self.rows.shape[0]

    def pack_centred(self, S2_upper: np.ndarray, f: int, m: np.ndarray) -> np.ndarray:
        """(d(d+1)/2,) packed S2 − f·m mᵀ, S2 Fortran-ordered with its upper triangle right (its flat
        view is free); the same elementwise operations as the full d×d form, so the same values."""
        return S2_upper.ravel(order="F")[self._flat_f] - f * (m[self.rows] * m[self.cols])

    def frobenius_weights(self, P: np.ndarray) -> np.ndarray:
        """(d(d+1)/2,) packed upper triangle of a symmetric C-ordered P, off-diagonal entries doubled."""
        p = np.take(P.ravel(), self._flat_c)
        p *= 2.0
        p[self._diag] = np.diag(P)
        return p
