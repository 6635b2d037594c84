"""Dense linear algebra of the eigenspace rebuild (thesis §3.4, eq 3.10–3.11): the λ leading
eigenpairs of the d×d scatter with deterministic signs, and the growing row buffers of the running
sums (`hiermap.eigenspace`).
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
