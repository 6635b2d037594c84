"""Stage 1 of LCAI: genetic algorithm over integer-coded submap configurations (thesis §4.3, §4.5.4).

Chromosome (eq 4.33): L(0) and every x(s) as integer offsets around the odometry values — pixels
for translations (× m_per_px), degrees for headings. Gene ranges are bounded: ±range_L0 for L(0),
±ceil(range_sigma·sqrt(P_s)) for x(s) (so the range follows the motion model of §4.5.3).

Initial population (`ga_init`): "random" is uniform in the ranges (thesis) with chromosome 0 = the
odometry chain; "greedy" (default, a decision) builds each chromosome submap by submap, drawing x(s)
among a few random candidates by their own match + deformation cost, so the first generation already
follows the image (the relative encoding makes a random chain wander far off within a few submaps).

Each generation: fitness F = exp(−(E − E_min)/T) over the whole population in one vectorized
energy evaluation (eq 4.31; dividing by exp(−E_min) leaves the roulette probabilities of eq 4.32
unchanged; T = 1 is the thesis literally), roulette selection (eq 4.32), single-point crossover
with p_c, per-gene mutation with p_m. **Decisions:** chromosome 0 of the first generation is the
odometry chain (zero offsets) and the rest are uniform in the ranges; `elite` best chromosomes survive
unchanged; a mutated gene is either redrawn uniformly in its range or nudged by ±1..3 (half each),
so the search keeps both exploration and pixel-level refinement; T defaults to 10 because with T=1
energy gaps of tens make selection greedy and the population collapses in a few generations.
Stops after `generations` or when the best energy has improved by less than `converge_rtol`
(relative) over `converge_generations` generations. Seeded: same seed, same result.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from hiermap.lcai.config import LcaiConfig
from hiermap.lcai.energy import EnergyModel
from hiermap.lcai.image import nearest, world_to_pixel
from hiermap.se2 import chain, compose, transform_points

log = logging.getLogger(__name__)


@dataclass
class GaResult:
    """Best configuration found: poses (n, 3), its energy, and per-generation best/mean energies."""

    poses: np.ndarray
    energy: float
    best_history: np.ndarray
    mean_history: np.ndarray
    generations: int


class GeneticAlgorithm:
    """GA over offsets of (L(0), x(1..n-1)); `run(L0_bar, rel_bar, rel_cov, m_per_px)` is the entry."""

    def __init__(self, model: EnergyModel, cfg: LcaiConfig) -> None:
        self.model = model
        self.cfg = cfg

    def gene_ranges(self, rel_cov: np.ndarray) -> np.ndarray:
        """(G,) int half-ranges: [L0 x, y, θ, x(1) Δx, Δy, Δγ, …]."""
        m = self.model.image.m_per_px
        sd = np.sqrt(np.stack([rel_cov[:, 0, 0], rel_cov[:, 1, 1], rel_cov[:, 2, 2]], axis=1))
        r_xy = np.ceil(self.cfg.range_sigma * sd[:, :2] / m)
        r_th = np.ceil(self.cfg.range_sigma * np.degrees(sd[:, 2:]))
        rel_r = np.maximum(np.concatenate([r_xy, r_th], axis=1), 1).reshape(-1)
        l0 = np.array([self.cfg.range_L0_px, self.cfg.range_L0_px, self.cfg.range_L0_deg])
        return np.concatenate([l0, rel_r]).astype(np.int64)

    def decode(self, genes: np.ndarray, L0_bar: np.ndarray, rel_bar: np.ndarray) -> np.ndarray:
        """Chromosomes (P, G) int -> poses (P, n, 3)."""
        m = self.model.image.m_per_px
        scale = np.array([m, m, np.pi / 180.0])
        P = genes.shape[0]
        off = genes.reshape(P, -1, 3) * scale
        L0 = L0_bar + off[:, 0]
        rel = rel_bar + off[:, 1:]
        return chain(L0, rel)

    def _greedy_population(
        self, rng: np.random.Generator, R: np.ndarray, L0_bar: np.ndarray, rel_bar: np.ndarray
    ) -> np.ndarray:
        """Chromosomes built submap by submap: gene triple s is the pick among K random candidates
        (candidate 0 = zero offset) with probability ∝ exp(−(f_s + ε·m_s)/T_init); chromosome 0 takes
        the best candidate every time. Vectorized over the population and the candidates."""
        cfg, model = self.cfg, self.model
        m = model.image.m_per_px
        scale = np.array([m, m, np.pi / 180.0])
        P, K = cfg.population, cfg.ga_init_candidates
        n = rel_bar.shape[0] + 1
        R3 = R.reshape(n, 3)
        genes = np.zeros((P, n, 3), dtype=np.int64)
        prev = np.broadcast_to(L0_bar, (P, 3)).astype(float)
        for s in range(n):
            cand = rng.integers(-R3[s], R3[s] + 1, size=(P, K, 3))
            cand[:, 0] = 0
            off = cand * scale
            if s == 0:
                L = prev[:, None, :] + off
                mcost = np.zeros((P, K))
            else:
                L = compose(prev[:, None, :], rel_bar[s - 1] + off)
                mcost = np.einsum("pki,ij,pkj->pk", off, model.info[s - 1], off)
            uv = world_to_pixel(model.image, transform_points(L, model.samples[s]))
            f = nearest(model.cost, uv, model.outside_cost).sum(-1) * model.sample_mask[s]
            score = f + model.submap_road(s, L) + model.epsilon * mcost
            w = np.exp(-(score - score.min(1, keepdims=True)) / cfg.ga_init_temperature)
            cum = np.cumsum(w / w.sum(1, keepdims=True), axis=1)
            pick = np.minimum((cum < rng.random((P, 1))).sum(1), K - 1)
            pick[0] = int(np.argmin(score[0]))
            genes[:, s] = cand[np.arange(P), pick]
            prev = L[np.arange(P), pick]
        return genes.reshape(P, -1)

    def _energy(self, genes: np.ndarray, L0_bar: np.ndarray, rel_bar: np.ndarray) -> np.ndarray:
        poses = self.decode(genes, L0_bar, rel_bar)
        return self.model.total(poses, exact=False)

    def run(self, L0_bar: np.ndarray, rel_bar: np.ndarray, rel_cov: np.ndarray) -> GaResult:
        cfg = self.cfg
        rng = np.random.default_rng(cfg.seed)
        R = self.gene_ranges(rel_cov)
        G = R.shape[0]
        P = cfg.population
        if cfg.ga_init == "greedy":
            pop = self._greedy_population(rng, R, L0_bar, rel_bar)
        else:
            pop = rng.integers(-R, R + 1, size=(P, G))
            pop[0] = 0
        E = self._energy(pop, L0_bar, rel_bar)
        best_hist, mean_hist = [], []
        best_E, best_g = float(E.min()), pop[int(E.argmin())].copy()
        last_improve_E, last_improve_gen = best_E, 0
        gen = 0
        for gen in range(1, cfg.generations + 1):
            order = np.argsort(E)
            elite = pop[order[: cfg.elite]].copy()
            fit = np.exp(-(E - E.min()) / cfg.temperature)
            prob = fit / fit.sum()
            parents = pop[rng.choice(P, size=P, p=prob)]
            # single-point crossover on consecutive pairs
            n_pairs = P // 2
            do_x = rng.random(n_pairs) < cfg.p_crossover
            cut = rng.integers(1, G, size=n_pairs) if G > 1 else np.ones(n_pairs, int)
            a, b = parents[0 : 2 * n_pairs : 2].copy(), parents[1 : 2 * n_pairs : 2].copy()
            tail = (np.arange(G)[None, :] >= cut[:, None]) & do_x[:, None]
            parents[0 : 2 * n_pairs : 2] = np.where(tail, b, a)
            parents[1 : 2 * n_pairs : 2] = np.where(tail, a, b)
            # mutation
            mut = rng.random((P, G)) < cfg.p_mutation
            redraw = rng.random((P, G)) < 0.5
            uniform = rng.integers(-R, R + 1, size=(P, G))
            creep = parents + rng.choice(np.array([-3, -2, -1, 1, 2, 3]), size=(P, G))
            new = np.where(redraw, uniform, np.clip(creep, -R, R))
            pop = np.where(mut, new, parents)
            if cfg.elite:
                pop[: cfg.elite] = elite
            E = self._energy(pop, L0_bar, rel_bar)
            i = int(E.argmin())
            if E[i] < best_E:
                best_E, best_g = float(E[i]), pop[i].copy()
            best_hist.append(best_E)
            mean_hist.append(float(E.mean()))
            if last_improve_E - best_E > cfg.converge_rtol * max(abs(last_improve_E), 1.0):
                last_improve_E, last_improve_gen = best_E, gen
            elif gen - last_improve_gen >= cfg.converge_generations:
                log.info("GA converged after %d generations (E=%.3f)", gen, best_E)
                break
        poses = self.decode(best_g[None], L0_bar, rel_bar)[0]
        return GaResult(poses, best_E, np.array(best_hist), np.array(mean_hist), gen)
