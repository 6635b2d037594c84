"""The information matrix of the heading-drift smoother and its factorisation (`hiermap.verify.drift`; ours).

`hiermap.verify.drift.HeadingDrift` solves H x = b for x = (E_0, r_0, E_1, r_1, …) (2K unknowns, K
knots, interleaved). H is a sum of small symmetric blocks: the integrated random walk between
consecutive knots k, k+1 (unknowns 2k … 2k+3: entries at most 3 off the diagonal) and one 4 × 4
block per loop measurement of E(s_t) − E(s_j) (the E unknowns of the two knots around s_t and of the
two around s_j; the cross entries lie 2·|k_t − k_j| off the diagonal). So H is a band of half-width
3 plus a few long-range entries, one group per pair of knots a measurement has linked.

`SparseInformation` keeps the band in LAPACK's lower banded form (4, n) and the long-range entries
in a dict keyed (row, col), row > col + 3; every entry receives the same floating-point additions,
in the same order, as the dense matrix would. `factorize` assembles H as a CSC matrix and factorises
it by sparse LU (SuperLU, `scipy.sparse.linalg.splu`) with a minimum-degree ordering of H's
symmetric pattern (`MMD_AT_PLUS_A`, symmetric mode) and no pivoting, which for a symmetric positive
definite H is a Cholesky factorisation in another form: the graph of H is the chain of knots plus
the chords the loops added, and a fill-reducing order of that graph keeps the factor about as sparse
as H (linear in K when the chords connect nearby passes, as revisits of a place do). Factorising
costs O(nnz(factor)) ≈ O(K) instead of the dense O(K³), a solve O(nnz(factor)) instead of O(K²).

`DenseInformation` is the former dense store with a dense Cholesky (`scipy.linalg.cho_factor`),
kept as the reference the tests and `hiermap bench verify --drift` compare against. Both give the
same H bit for bit; the solutions agree to round-off (different elimination orders). Both answer
`covariance(idx)`, the entries of H⁻¹ among a few unknowns, from columns of H⁻¹ cached until H
changes (the verifier asks about the same knots many times between two changes).
"""

from __future__ import annotations

import abc

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

BAND = 3  # half-width of the chain prior's band in the interleaved (E_k, r_k) order
CACHED_COLUMNS = 64  # columns of H⁻¹ kept until H changes (at 100 km, 160 kB each)


class _Covariance(abc.ABC):
    """Entries of Σ = H⁻¹ from cached columns (one solve for the missing ones), until H changes."""

    n: int
    _cols: dict[int, np.ndarray]

    @abc.abstractmethod
    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """H⁻¹ rhs for rhs (n,) or (n, m) (each store's own factorisation)."""

    def covariance(self, idx: np.ndarray) -> np.ndarray:
        """Σ restricted to the distinct unknowns idx (u,): (u, u)."""
        missing = [int(i) for i in idx if int(i) not in self._cols]
        if missing:
            E = np.zeros((self.n, len(missing)))
            E[missing, np.arange(len(missing))] = 1.0
            X = self.solve(E).reshape(self.n, len(missing))
            for k, i in enumerate(missing):
                self._cols[i] = X[:, k].copy()
        S = np.stack([self._cols[int(i)][idx] for i in idx], axis=1)
        while len(self._cols) > CACHED_COLUMNS:
            del self._cols[next(iter(self._cols))]  # the oldest first
        return S


class SparseInformation(_Covariance):
    """Symmetric n × n information matrix: a band of half-width `BAND` plus long-range entries."""

    def __init__(self) -> None:
        self.n = 0
        self._band = np.zeros((BAND + 1, 64))  # _band[d, j] = H[j + d, j]
        self._far: dict[tuple[int, int], float] = {}  # (i, j), i > j + BAND: H[i, j]
        self._lu: scipy.sparse.linalg.SuperLU | None = None
        self._cols = {}

    def resize(self, n: int) -> None:
        """Grow to n unknowns (new rows and columns zero)."""
        if n > self._band.shape[1]:
            grown = np.zeros((BAND + 1, max(n, 2 * self._band.shape[1])))
            grown[:, : self.n] = self._band[:, : self.n]
            self._band = grown
        self.n = max(self.n, int(n))
        self._lu, self._cols = None, {}

    def add_block(self, idx: np.ndarray, block: np.ndarray) -> None:
        """H[idx[p], idx[q]] += block[p, q] for a symmetric block (m, m) on distinct indices idx (m,)."""
        ii = [int(i) for i in idx]
        for p, i in enumerate(ii):
            for q, j in enumerate(ii):
                if i < j:
                    continue
                if i - j <= BAND:
                    self._band[i - j, j] += block[p, q]
                else:
                    self._far[(i, j)] = self._far.get((i, j), 0.0) + float(block[p, q])
        self._lu, self._cols = None, {}

    def matrix(self) -> scipy.sparse.csc_matrix:
        """H as a symmetric CSC matrix (n, n), explicit zeros of the band dropped."""
        n = self.n
        rows, cols, vals = [], [], []
        for d in range(BAND + 1):
            j = np.arange(n - d)
            v = self._band[d, : n - d]
            keep = v != 0.0
            rows.append(j[keep] + d)
            cols.append(j[keep])
            vals.append(v[keep])
            if d:
                rows.append(j[keep])
                cols.append(j[keep] + d)
                vals.append(v[keep])
        if self._far:
            ij = np.array(list(self._far.keys()), np.int64)
            v = np.array(list(self._far.values()))
            rows += [ij[:, 0], ij[:, 1]]
            cols += [ij[:, 1], ij[:, 0]]
            vals += [v, v]
        return scipy.sparse.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                                       shape=(n, n))

    def factorize(self) -> None:
        """Factorise H (no-op when unchanged since the last call)."""
        if self._lu is None:
            self._lu = scipy.sparse.linalg.splu(self.matrix(), permc_spec="MMD_AT_PLUS_A",
                                                diag_pivot_thresh=0.0, options={"SymmetricMode": True})

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """H⁻¹ rhs for rhs (n,) or (n, m)."""
        self.factorize()
        assert self._lu is not None
        return self._lu.solve(np.ascontiguousarray(rhs, np.float64))

    @property
    def factor_nnz(self) -> int:
        """Nonzeros of the current factor (L + U; 0 before the first factorisation)."""
        return 0 if self._lu is None else int(self._lu.nnz)

    def __deepcopy__(self, memo: dict) -> SparseInformation:
        c = SparseInformation.__new__(SparseInformation)
        c.n, c._band, c._far, c._lu = self.n, self._band.copy(), dict(self._far), None  # refactorised lazily
        c._cols = {i: col.copy() for i, col in self._cols.items()}
        return c


class DenseInformation(_Covariance):
    """The same interface over a dense n × n matrix and a dense Cholesky (the reference)."""

    def __init__(self) -> None:
        self.n = 0
        self._H = np.zeros((0, 0))
        self._factor: tuple[np.ndarray, bool] | None = None
        self._cols = {}

    def resize(self, n: int) -> None:
        if n > self.n:
            H = np.zeros((n, n))
            H[: self.n, : self.n] = self._H
            self._H, self.n = H, int(n)
        self._factor, self._cols = None, {}

    def add_block(self, idx: np.ndarray, block: np.ndarray) -> None:
        ii = np.asarray(idx, np.int64)
        self._H[np.ix_(ii, ii)] += block
        self._factor, self._cols = None, {}

    def matrix(self) -> np.ndarray:
        return self._H

    def factorize(self) -> None:
        if self._factor is None:
            self._factor = scipy.linalg.cho_factor(self._H, lower=True, check_finite=False)

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        self.factorize()
        assert self._factor is not None
        return scipy.linalg.cho_solve(self._factor, rhs, check_finite=False)
