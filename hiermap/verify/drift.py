"""Heading-drift tracking between passes (`hiermap.verify`; our addition, not in the thesis).

The verify stage checks a registration's rotation θ_T against the odometric heading change between
the two frames (`hiermap.verify.factors.heading_factor`). Dead-reckoned heading drifts: on the Intel log by
≈ −0.057 rad per metre of travel, nearly linearly (a heading bias; ≈ 29 rad over its 501 m), so
between correct matches 50–100 m apart the raw odometric heading is off by ~2–5 rad (mod 2π) and a
tolerance loose enough for them passes aliases seen at 90° or 180°. Each confident verified match
between the current frame t and a stored frame j measures the drift *difference*

    m = wrap(θ_odom(t) − θ_odom(j) − θ_T) ≈ E(s_t) − E(s_j)   (mod 2π),

E(s) the odometric heading error as a function of the odometric travel s. `HeadingDrift` fits E
online (causal: frame t uses the matches up to t) as a 1-D linear-Gaussian smoother, locally
linear: knots every `knot_m` metres of travel carry (E_k, r_k), the drift and its rate, with the
integrated random walk

    E_{k+1} = E_k + r_k·Δ + w_E,  w_E ~ N(0, q_E·Δ);   r_{k+1} = r_k + w_r,  w_r ~ N(0, q_r·Δ);
    E_0 = 0 (gauge),  r_0 ~ N(0, σ_r0²),

E(s) linear between knots, and each accepted match a measurement of E(s_t) − E(s_j) with std
`meas_std_rad`. The rate prior lets a bias learnt on one stretch predict a span no match has
covered yet. Robustness (aliases are matches too): a measurement is unwrapped to the 2π branch
nearest the prediction and accepted only when the prediction is unambiguous (predicted std ≤
`max_std_rad`) and it lies within `gate_sigmas` predicted standard deviations (+ measurement
noise) of it: a wrong-heading alias disagrees with a prediction made from earlier correct matches
and is refused. `predict` gives the mean and std of E(s_t) − E(s_j) for any stored travel s_j, which
the verifier uses in place of the raw odometric heading change when it is tighter.

Cost: the information matrix H (2K × 2K, K = travel / knot_m: 100 unknowns on Intel's 501 m, 384
on Infinite Corridor's 1.9 km, 20 000 at 100 km) is the chain prior's band plus the entries loop
measurements add between far knots; `hiermap.verify.drift_info.SparseInformation` stores it sparse
(O(K + distinct linked knot pairs) memory) and factorises it by sparse LU with a fill-reducing
order, once per frame at most (only after a new measurement or a new knot): O(nnz(factor)), near
linear in K when loops join passes of the same places (street grids: 11 / 14 / 24 nonzeros per
unknown at 1 / 10 / 100 km), like a dense factor of the loop-linked knots only when loops join
arbitrary, unrelated travel. `predict` takes
the few entries of H⁻¹ it needs from cached columns (one O(nnz) solve for the knots not asked about
since H last changed, then O(1) per pair). The former dense store and Cholesky (O(K³) per update,
O(K²) per prediction, 32·K² bytes) is kept as `solver="dense"`, the reference; the two agree to
round-off (on Intel, ACES, Infinite Corridor and jungle: predictions within 6e-10 rad, every
verified claim the same). `hiermap bench verify --drift` (CPU ms, street-grid runs, seed 0):
per update 1.1 / 3.9 / 67 ms at 1 / 10 / 100 km sparse against 0.65 / 108 / – (3.2 GB) dense; per
new predicted pair 0.19 / 0.36 / 3.6 ms against 0.26 / 4.3 / –; per cached pair ≈ 0.05–0.1 ms.
Loops to uniformly random earlier travel (`--drift-world random`, the worst case): 1.1 / 8.8 / 891
ms per update.
"""

from __future__ import annotations

import numpy as np

from hiermap.se2 import wrap_angle
from hiermap.verify.drift_info import DenseInformation, SparseInformation

_GAUGE_INFO = 1e8  # information of the E_0 = 0 prior (the drift is only defined up to a constant)
SOLVERS = ("sparse", "dense")


class HeadingDrift:
    """Online estimate of the odometric heading drift E(s) (rad) along the odometric travel s (m).

    solver: "sparse" (default; `hiermap.verify.drift_info.SparseInformation`) or "dense" (the former
    dense Cholesky, the reference the tests and the bench compare against; same numbers to round-off).
    """

    def __init__(self, knot_m: float = 10.0, rate_prior_rad_per_m: float = 0.05,
                 drift_walk_rad_per_sqrt_m: float = 0.04, rate_walk: float = 0.0001,
                 meas_std_rad: float = 0.1, gate_sigmas: float = 3.0, max_std_rad: float = 1.0,
                 gate_max_rad: float = 0.8, solver: str = "sparse") -> None:
        if not (knot_m > 0 and rate_prior_rad_per_m > 0 and meas_std_rad > 0):
            raise ValueError("knot_m, rate_prior_rad_per_m and meas_std_rad must be > 0")
        if solver not in SOLVERS:
            raise ValueError(f"solver={solver!r}: use one of {SOLVERS}")
        self.knot_m = float(knot_m)
        self.q_e = float(drift_walk_rad_per_sqrt_m) ** 2  # rad² per m
        self.q_r = float(rate_walk) ** 2  # (rad/m)² per m
        self.meas_var = float(meas_std_rad) ** 2
        self.gate_sigmas = float(gate_sigmas)
        self.max_std_rad = float(max_std_rad)
        self.gate_max_rad = float(gate_max_rad)
        self._n = 0  # knots
        self._info = SparseInformation() if solver == "sparse" else DenseInformation()  # H (2K × 2K)
        self._b = np.zeros(64)  # information vector, the first 2K entries used
        self._r0_info = 1.0 / float(rate_prior_rad_per_m) ** 2
        self._mean = np.zeros(0)
        self._fresh = False  # _mean solves the current H, b
        self.n_measurements = 0  # accepted
        self.n_refused = 0
        self._grow(2)

    # -- model ---------------------------------------------------------------------------------------
    def _grow(self, n_knots: int) -> None:
        """Extend the knot grid to n_knots knots (prior blocks for the new segments)."""
        if n_knots <= self._n:
            return
        size = 2 * n_knots
        self._info.resize(size)
        if size > len(self._b):
            self._b = np.concatenate([self._b, np.zeros(max(size, 2 * len(self._b)) - len(self._b))])
        if self._n == 0:
            self._info.add_block(np.array([0, 1]), np.diag([_GAUGE_INFO, self._r0_info]))
        d = self.knot_m
        w_e, w_r = 1.0 / (self.q_e * d), 1.0 / (self.q_r * d)
        c = np.array([1.0, -1.0, -d])  # E_{k+1} − E_k − r_k·Δ
        walk_e = w_e * np.outer(c, c)
        walk_r = np.array([[w_r, -w_r], [-w_r, w_r]])  # r_{k+1} − r_k
        for k in range(max(0, self._n - 1), n_knots - 1):
            self._info.add_block(np.array([2 * k + 2, 2 * k, 2 * k + 1]), walk_e)
            self._info.add_block(np.array([2 * k + 1, 2 * k + 3]), walk_r)
        self._n = n_knots
        self._fresh = False

    def _coeffs(self, s_now_m: float, s_then_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Indices (n, 4) and coefficients (n, 4) of the rows c with c·x = E(s_now) − E(s_then) for
        stored travels s_then_m (n,) m (E linear between knots; an index may repeat in a row)."""
        s_then = np.atleast_1d(np.asarray(s_then_m, np.float64))
        need = int(np.floor(max(float(s_now_m), float(s_then.max(initial=0.0)), 0.0) / self.knot_m)) + 2
        self._grow(need)
        idx, val = np.zeros((len(s_then), 4), np.int64), np.zeros((len(s_then), 4))
        for col, s, sign in ((0, np.full(len(s_then), float(s_now_m)), 1.0), (2, s_then, -1.0)):
            u = np.maximum(s, 0.0) / self.knot_m
            k = np.floor(u).astype(np.int64)
            a = u - k
            idx[:, col], idx[:, col + 1] = 2 * k, 2 * k + 2
            val[:, col], val[:, col + 1] = sign * (1.0 - a), sign * a
        return idx, val

    def _solve(self) -> None:
        if not self._fresh:
            self._mean = self._info.solve(self._b[: 2 * self._n])
            self._fresh = True

    # -- public --------------------------------------------------------------------------------------
    def predict(self, s_now_m: float, s_then_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean (n,) and std (n,) in radians of E(s_now) − E(s_then) for stored travels s_then (n,) m:
        the odometric heading change between the two frames minus this is the drift-corrected one.
        Cost: O(1) per pair from the cached columns of Σ of its four knots' E unknowns, one solve
        (O(K) with the sparse factor) for the columns not cached yet."""
        idx, val = self._coeffs(s_now_m, s_then_m)
        self._solve()
        mean = (val * self._mean[idx]).sum(axis=1)
        u = np.unique(idx)
        S = self._info.covariance(u)
        pos = np.searchsorted(u, idx)  # (n, 4) into u
        var = np.einsum("ia,ib,iab->i", val, val, S[pos[:, :, None], pos[:, None, :]])
        return mean, np.sqrt(np.maximum(var, 0.0))

    def drift_at(self, s_m: np.ndarray) -> np.ndarray:
        """Mean drift E(s) (n,) rad at travels s_m (n,) m, relative to E(0) = 0 (the current estimate)."""
        s = np.maximum(np.asarray(s_m, np.float64), 0.0)
        self._grow(int(np.floor(float(s.max(initial=0.0)) / self.knot_m)) + 2)
        self._solve()
        e = self._mean[0::2]
        return np.interp(s, self.knot_m * np.arange(self._n), e) - e[0]

    def add(self, s_now_m: float, s_then_m: float, measured_rad: float) -> bool:
        """Offer one match's measurement wrap(Δθ_odom − θ_T) (rad) of E(s_now) − E(s_then); True when
        accepted (unambiguous prediction, within the gate), then the estimate includes it."""
        mean, std = self.predict(s_now_m, np.array([s_then_m]))
        if not self.accepts(mean, std, np.array([measured_rad]))[0]:
            self.n_refused += 1
            return False
        mu = float(mean[0])
        self.add_unwrapped(s_now_m, s_then_m, mu + float(wrap_angle(measured_rad - mu)))
        return True

    def accepts(self, mean: np.ndarray, std: np.ndarray, measured_rad: np.ndarray) -> np.ndarray:
        """(n,) bool: each measurement (rad) against its prediction (mean, std (n,) rad): informative
        (std ≤ max_std_rad) and its 2π branch nearest the mean within the gate min(gate_max_rad,
        gate_sigmas · √(std² + meas_var)). The test of `add`, for all at once
        (`hiermap.verify.drift_monitor` scores models with it)."""
        m = mean + wrap_angle(measured_rad - mean)  # the 2π branch nearest the prediction
        gate = np.minimum(self.gate_max_rad, self.gate_sigmas * np.sqrt(std * std + self.meas_var))
        return (std <= self.max_std_rad) & (np.abs(m - mean) <= gate)

    def add_unwrapped(self, s_now_m: float, s_then_m: float, drift_rad: float) -> None:
        """Add one measurement of E(s_now) − E(s_then) = drift_rad (rad, its 2π branch already chosen,
        e.g. by `hiermap.verify.passes`), without the gate."""
        idx, val = self._coeffs(s_now_m, np.array([s_then_m]))
        u, inv = np.unique(idx[0], return_inverse=True)
        c = np.zeros(len(u))
        np.add.at(c, inv, val[0])  # a knot shared by both ends: its two coefficients summed
        self._info.add_block(u, np.outer(c, c) / self.meas_var)
        self._b[u] += c * (float(drift_rad) / self.meas_var)
        self._fresh = False
        self.n_measurements += 1
