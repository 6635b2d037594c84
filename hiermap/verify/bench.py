"""Cost of the verification stage per frame on a real frame sequence (`hiermap bench verify`).

`global_search_ms(n_frames)` times the global descriptor search alone at map scale.
`verify_costs(frames, cfg)` runs the pipeline's first three stages over the frames once, then times
`Verifier.step` alone on every frame (wall clock and this process's CPU time), so the figures are
the verification cost the pipeline adds, independent of the filter's. Rebuild frames are included
(verification does nothing special on them).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from hiermap.types import Frame


@dataclass(frozen=True)
class VerifyCost:
    """Per-frame cost of `Verifier.step`, milliseconds; n_verified: frames whose claim was registered."""

    n_frames: int
    n_verified: int
    wall_median_ms: float
    wall_p99_ms: float
    cpu_median_ms: float
    cpu_p99_ms: float
    cpu_mean_ms: float


def verify_costs(frames: Sequence[Frame], cfg: object | None = None,
                 progress: Callable[[int, int], None] | None = None) -> VerifyCost:
    """Time the verify stage over `frames` with a `hiermap.pipeline.PipelineConfig` (None: defaults)."""
    from hiermap.pipeline import HierMapper, PipelineConfig
    from hiermap.segmentation import FrameRejected
    from hiermap.verify.verifier import Verifier

    pcfg = cfg if cfg is not None else PipelineConfig()
    mapper = HierMapper(pcfg.model_copy(update={"verify": pcfg.verify.model_copy(update={"enabled": False})}))
    inputs = []
    for i, f in enumerate(frames):
        try:
            out = mapper.step(f)
        except FrameRejected:
            continue
        inputs.append((f, out.label, out.belief))
        if progress:
            progress(i + 1, 2 * len(frames))
    verifier = Verifier(pcfg.verify)
    wall, cpu, n_ver = [], [], 0
    for i, (f, label, belief) in enumerate(inputs):
        w0, c0 = time.perf_counter(), time.process_time()
        ver = verifier.step(f, label, belief)
        cpu.append((time.process_time() - c0) * 1e3)
        wall.append((time.perf_counter() - w0) * 1e3)
        n_ver += int(ver.matched_seq >= 0)
        if progress:
            progress(len(frames) + i + 1, 2 * len(frames))
    w, c = np.asarray(wall or [0.0]), np.asarray(cpu or [0.0])
    return VerifyCost(len(inputs), n_ver, float(np.median(w)), float(np.percentile(w, 99)),
                      float(np.median(c)), float(np.percentile(c, 99)), float(c.mean()))


def global_search_ms(n_frames: int = 100_000, n_queries: int = 50, k: int = 5, seed: int = 0
                     ) -> tuple[float, float]:
    """(median, p99) ms of `ScanStore.nearest_global` over a store of n_frames seeded random
    descriptors (the search is independent of the points, so none are stored), k nearest, no frame
    excluded but the last 1 %: the descriptor search's cost at map scale."""
    from hiermap.verify.config import VerifyConfig
    from hiermap.verify.store import ScanStore

    cfg = VerifyConfig()
    rng = np.random.default_rng(seed)
    desc = rng.uniform(0.0, cfg.descriptor_clip_m, (n_frames, cfg.descriptor_size)).astype(np.float32)
    store = ScanStore(cfg)
    empty = np.zeros((0, 2))
    for i in range(n_frames):
        store.add(i, i // 10, 0.1 * i, desc[i], empty)
    ms = []
    for q in range(n_queries):
        t0 = time.perf_counter()
        store.nearest_global(desc[q] + 0.1, 0.099 * n_frames, k)
        ms.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(ms)), float(np.percentile(ms, 99))
