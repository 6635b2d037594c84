"""Cost of the heading-drift smoother against travel, sparse vs dense (`hiermap bench verify --drift`).

`synthetic_loops(travel_m, seed)` simulates the loop measurements a long run offers the drift model
(`hiermap.verify.drift.HeadingDrift`): a vehicle drives a random route on a street grid (`block_m`
blocks, `grid` × `grid` of them, by default sized so that each street is driven about four times;
no U-turns) with a heading drift E(s) = rate·s + a random walk; every
`loop_every_m` (uniform in the range, seeded) of travel, when it drives a street it has driven
before, it measures E(s_t) − E(s_j) against a random earlier pass at the same place, `burst`
consecutive metres. Revisits of places are what links knots far apart in travel, so the chords of the
information matrix connect passes of the same place, as on a real map (`world="random"`: each loop
against a uniformly random earlier travel instead, the worst case for the sparse factorisation).

`drift_costs(travel_m, solver, ...)` loads a model with every measurement but the last `n_updates`,
then times one update (add a measurement, refactorise, solve the mean: what the verifier does per
accepted match) on each of those, and `n_predicts` predictions of one pair (a random earlier travel
against the last) with the factor ready (what each checked registration costs), first with knots
not asked about yet, then the same pairs again (cached columns of H⁻¹, as the verifier's repeated
questions about one frame's candidates are), in milliseconds of this process's CPU time (medians).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from hiermap.verify.drift import HeadingDrift

_MOVES = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]])


def synthetic_loops(travel_m: float, seed: int = 0, loop_every_m: tuple[float, float] = (50.0, 200.0),
                    burst: int = 5, block_m: float = 100.0, grid: int | None = None, world: str = "grid"
                    ) -> np.ndarray:
    """(m, 3) loop measurements (s_now_m, s_then_m, E(s_now) − E(s_then) rad, unwrapped) along a
    seeded synthetic run of travel_m metres, in travel order (see the module docstring)."""
    if world not in ("grid", "random"):
        raise ValueError(f"world={world!r}: use 'grid' or 'random'")
    rng = np.random.default_rng(seed)
    if grid is None:  # streets 2·grid·(grid + 1)·block_m long in all: each driven ~4 times
        grid = max(1, int(round(np.sqrt(travel_m / (8.0 * block_m)))))
    n_steps = int(np.ceil(travel_m / block_m))
    walk = np.cumsum(rng.normal(0.0, 0.04 * np.sqrt(block_m), n_steps + 1))  # E at each intersection
    rate = rng.uniform(-0.06, 0.06)

    def E(s: np.ndarray) -> np.ndarray:
        return rate * s + np.interp(s, block_m * np.arange(n_steps + 1), walk)

    passes: dict[tuple, list[tuple[float, bool]]] = {}  # street -> (travel at its start, forwards)
    node, heading = np.array([grid // 2, grid // 2]), 0
    next_loop = rng.uniform(*loop_every_m)
    out: list[tuple[float, float]] = []
    for step in range(n_steps):
        turns = [h for h in (heading, (heading + 1) % 4, (heading + 3) % 4)
                 if np.all((node + _MOVES[h] >= 0) & (node + _MOVES[h] <= grid))]
        heading = turns[int(rng.integers(len(turns)))]
        nxt = node + _MOVES[heading]
        a, b = tuple(node), tuple(nxt)
        street, fwd = (min(a, b), max(a, b)), a < b
        s0 = step * block_m
        earlier = passes.setdefault(street, [])
        next_loop = max(next_loop, s0)
        while next_loop + burst <= s0 + block_m:
            if not earlier and world == "grid":
                next_loop = s0 + block_m  # a new street: the loop waits for a revisited one
                break
            for k in range(burst):
                s_now = next_loop + k
                if world == "random":
                    s_then = rng.uniform(0.0, max(0.0, s_now - 20.0))
                else:
                    t0, f0 = earlier[int(rng.integers(len(earlier)))]
                    off = s_now - s0
                    s_then = t0 + (off if f0 == fwd else block_m - off)
                out.append((s_now, s_then))
            next_loop += rng.uniform(*loop_every_m)
        earlier.append((s0, fwd))
        node = nxt
    pairs = np.asarray(out, np.float64).reshape(-1, 2)
    pairs = pairs[pairs[:, 0] <= travel_m]
    return np.column_stack([pairs, E(pairs[:, 0]) - E(pairs[:, 1])])


@dataclass(frozen=True)
class DriftCost:
    """Costs of one model at one travel: CPU ms (medians); nnz of H and of its factor (sparse only)."""

    travel_m: float
    solver: str
    n_knots: int
    n_measurements: int
    update_ms: float
    predict_ms: float  # a pair of knots not asked about since H last changed
    predict_cached_ms: float  # the same pairs again
    nnz_info: int
    nnz_factor: int


def drift_costs(loops: np.ndarray, solver: str, n_updates: int = 10, n_predicts: int = 30, seed: int = 0
                ) -> DriftCost:
    """Time `HeadingDrift` (solver "sparse" or "dense") on the loop measurements (m, 3) of
    `synthetic_loops` (see the module docstring)."""
    if len(loops) <= n_updates:
        raise ValueError(f"{len(loops)} loop measurements: need more than n_updates={n_updates}")
    hd = HeadingDrift(solver=solver)
    travel = float(loops[:, :2].max())
    hd.drift_at(np.array([travel]))  # the whole knot grid at once (the dense grid copies on growth)
    for s_now, s_then, m in loops[:-n_updates]:
        hd.add_unwrapped(s_now, s_then, m)
    upd = []
    for s_now, s_then, m in loops[-n_updates:]:
        c0 = time.process_time()
        hd.add_unwrapped(s_now, s_then, m)
        hd.drift_at(np.array([s_now]))  # refactorise and solve the mean
        upd.append(time.process_time() - c0)
    s_now = float(loops[-1, 0])
    pred: list[list[float]] = [[], []]
    for rep in range(2):  # new knots (one solve each), then the same pairs again (cached columns)
        for s_then in np.random.default_rng(seed).uniform(0.0, s_now, n_predicts):
            c0 = time.process_time()
            hd.predict(s_now, np.array([s_then]))
            pred[rep].append(time.process_time() - c0)
    info = hd._info
    nnz_factor = int(getattr(info, "factor_nnz", 0))
    nnz_info = int(info.matrix().nnz) if solver == "sparse" else int(np.count_nonzero(info.matrix()))
    return DriftCost(travel, solver, hd._n, len(loops), 1e3 * float(np.median(upd)),
                     1e3 * float(np.median(pred[0])), 1e3 * float(np.median(pred[1])), nnz_info, nnz_factor)
