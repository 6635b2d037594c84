"""`hiermap bench core`: cost of the method core (segmentation, eigenspace, Bayes filter; thesis §3.6.7).

Three measurements, all on seeded synthetic 361-beam frames (hiermap.benchmarks.synthetic):

* per-stage step cost (median, p99) once the map holds `n_submaps` submaps (one 10 m node each),
  excluding the rebuild frames; the stages are driven exactly as in the pipeline;
* eigenspace rebuild time against the number of stored frames (same number of submaps), which the
  running sums make flat (method.md §2 Decision);
* peak traced memory (tracemalloc) and max RSS of a full HierMapper run over `memory_frames` frames;
* the Bayes filter's step cost against the size of the map (`filter_map_costs`: n mapped nodes with
  5 exemplars each, i.e. n × 10 m of travel at the default 2 m exemplar spacing), which the
  node-exemplar likelihood makes O(n): one float32 mat-vec over the exemplars per frame.

Step and rebuild times are this process's CPU time (`time.process_time`, so a busy shared machine
does not count other processes' slices against us); the memory run reports wall-clock seconds.
OpenBLAS threads matter (run with OPENBLAS_NUM_THREADS=1 on a shared machine, docs/method-impl.md).
"""

from __future__ import annotations

import resource
import time
import tracemalloc
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from hiermap.bayes import TopologicalFilter
from hiermap.eigenspace import Eigenspace, EigenspaceConfig
from hiermap.pipeline import HierMapper
from hiermap.segmentation import Segmenter
from hiermap.types import EigenFrame, EigenModel, Frame, Label

STEP_M = 1.0


def frame_stream(n: int, n_beams: int, submap_len: int, seed: int) -> Iterator[Frame]:
    """`n` random 361-beam frames whose appearance jumps every `submap_len` frames (1 m apart)."""
    rng = np.random.default_rng(seed)
    base = rng.uniform(1, 20, n_beams)
    inc = np.pi / (n_beams - 1)
    for i in range(n):
        if i % submap_len == 0:
            base = rng.uniform(1, 20, n_beams)
        z = (base + 0.1 * rng.standard_normal(n_beams)).astype(np.float32)
        yield Frame(i, 0.1 * i, z, -np.pi / 2, inc, 30.0, np.array([STEP_M, 0.0, 0.0]) if i else np.zeros(3))


def forced_label(i: int, submap_len: int, node_every: int) -> Label:
    """Label with a submap every `submap_len` frames and a node every `node_every` frames within it."""
    sub = i // submap_len
    k = i % submap_len
    nodes_per_sub = -(-submap_len // node_every)
    node = sub * nodes_per_sub + k // node_every
    return Label(i, sub, node, k == 0, k % node_every == 0, "", 0.0, 0.0, i * STEP_M, np.zeros(3))


@dataclass
class StageCost:
    name: str
    median_ms: float
    p99_ms: float
    n: int


def _stats(name: str, t: list[float]) -> StageCost:
    a = np.asarray(t) * 1e3
    return StageCost(name, float(np.median(a)), float(np.percentile(a, 99)), len(a))


def step_costs(n_beams: int = 361, n_components: int = 40, n_submaps: int = 500, submap_len: int = 10,
               n_measure: int = 2000, seed: int = 0,
               progress: Callable[[int, int], None] | None = None) -> list[StageCost]:
    """Per-stage step cost with `n_submaps` mapped submaps; rebuild frames excluded."""
    es = Eigenspace(EigenspaceConfig(n_components=n_components))
    tf = TopologicalFilter()
    seg = Segmenter()
    n_warm = n_submaps * submap_len + 1
    total = n_warm + n_measure
    t_seg, t_eig, t_bay, t_all = [], [], [], []
    pc = time.process_time
    for i, f in enumerate(frame_stream(total, n_beams, submap_len, seed)):
        measuring = i >= n_warm
        if not measuring:
            lab = forced_label(i, submap_len, submap_len)
        else:  # after warm-up: one long submap (no rebuild but the first), a node every 10 m
            k = i - n_warm
            lab = Label(i, n_submaps, n_submaps + k // 10, k == 0, k % 10 == 0, "", 0.0, 0.0, i * STEP_M,
                        np.zeros(3))
        t0 = pc()
        seg.step(f)
        t1 = pc()
        eig, model = es.step(f, lab)
        t2 = pc()
        tf.step(lab, eig, model)
        t3 = pc()
        if measuring and model is None:
            t_seg.append(t1 - t0)
            t_eig.append(t2 - t1)
            t_bay.append(t3 - t2)
            t_all.append(t3 - t0)
        if progress is not None and i % 200 == 0:
            progress(i, total)
    return [_stats("segmentation", t_seg), _stats("eigenspace", t_eig), _stats("bayes filter", t_bay),
            _stats("pipeline (sum)", t_all)]


def rebuild_times(stored: tuple[int, ...] = (1_000, 10_000, 100_000), n_submaps: int = 500,
                  n_beams: int = 361, n_components: int = 40, seed: int = 0,
                  progress: Callable[[int, int], None] | None = None,
                  exemplar_spacing_m: float | None = 2.0) -> list[tuple[int, int, float]]:
    """[(stored frames, submaps, median ms of the last 5 rebuilds)] with the same number of submaps.

    Frames are 1 m apart, so with exemplars on (every `exemplar_spacing_m`) their number, and the
    projection of them at each rebuild, grows with the frames here; `None` measures the sums alone.
    """
    rows = []
    for n in stored:
        submap_len = max(2, n // n_submaps)
        es = Eigenspace(EigenspaceConfig(n_components=n_components, exemplar_spacing_m=exemplar_spacing_m))
        times: list[float] = []
        for i, f in enumerate(frame_stream(n + 1, n_beams, submap_len, seed)):
            lab = forced_label(i, submap_len, submap_len)
            t0 = time.process_time()
            _, model = es.step(f, lab)
            if model is not None:
                times.append(time.process_time() - t0)
            if progress is not None and i % 1000 == 0:
                progress(i, n)
        rows.append((n, len(es._ids), float(np.median(times[-5:]) * 1e3)))
    return rows


def peak_memory(n_frames: int = 100_000, submap_len: int = 200, n_beams: int = 361, seed: int = 0,
                progress: Callable[[int, int], None] | None = None) -> tuple[float, float, float]:
    """(peak traced MB, max RSS MB, seconds) of a HierMapper run over `n_frames` frames."""
    mapper = HierMapper()
    tracemalloc.start()
    t0 = time.perf_counter()
    for i, f in enumerate(frame_stream(n_frames, n_beams, submap_len, seed)):
        mapper.step(f)
        if progress is not None and i % 1000 == 0:
            progress(i, n_frames)
    dt = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return peak / 2**20, rss_mb, dt


def synthetic_model(n_nodes: int, n_components: int = 40, per_node: int = 5, n_beams: int = 361,
                    seed: int = 0) -> EigenModel:
    """A seeded EigenModel with one 10-frame submap per node and `per_node` exemplars around each node."""
    rng = np.random.default_rng(seed)
    lam = n_components
    means = 3.0 * rng.standard_normal((n_nodes, lam))
    ex = np.repeat(means, per_node, axis=0) + rng.standard_normal((n_nodes * per_node, lam))
    ids = np.arange(n_nodes, dtype=np.int64)
    return EigenModel(version=1, seq=0, mean=np.zeros(n_beams), basis=np.zeros((n_beams, lam)),
                      submap_ids=ids, submap_means=means, submap_spreads=np.full(n_nodes, 40.0),
                      submap_counts=np.full(n_nodes, 10, np.int64), eigenvalues=np.ones(lam), node_ids=ids,
                      node_means=means, node_counts=np.full(n_nodes, 10, np.int64),
                      exemplar_nodes=np.repeat(ids, per_node), exemplar_w=ex)


def filter_map_costs(n_nodes: tuple[int, ...] = (500, 2_000, 10_000), n_measure: int = 1000,
                     n_components: int = 40, seed: int = 0,
                     progress: Callable[[int, int], None] | None = None) -> list[tuple[int, int, StageCost]]:
    """[(mapped nodes, exemplars, Bayes step cost)] with a map of n nodes (frames 1 m apart, 10 m nodes).

    The filter first follows the n nodes' labels without a model (cheap), then gets the synthetic
    model and is timed over `n_measure` frames of new travel whose eigenframes lie near the mapped
    nodes' (so the posterior moves as on a revisit).
    """
    rows = []
    for n in n_nodes:
        tf = TopologicalFilter()
        model = synthetic_model(n, n_components, seed=seed)
        warm = 10 * n + 30
        for i in range(warm):
            sub = i // 10
            tf.step(Label(i, sub, sub, i % 10 == 0, i % 10 == 0, "", 0.0, 0.0, float(i), np.zeros(3)),
                    EigenFrame(i, 0, np.zeros(n_components)), None)
        rng = np.random.default_rng(seed + 1)
        times = []
        for j in range(n_measure + 1):
            i = warm + j
            lab = Label(i, n + 3, n + 3 + j // 10, False, j % 10 == 0 and j > 0, "", 0.0, 0.0, float(i),
                        np.zeros(3))
            w = model.submap_means[(j // 10) % n] + rng.standard_normal(n_components)
            t0 = time.process_time()
            tf.step(lab, EigenFrame(i, 1, w), model if j == 0 else None)
            if j:  # the first step takes the model (its one-off kernel set-up)
                times.append(time.process_time() - t0)
            if progress is not None and j % 200 == 0:
                progress(j, n_measure)
        rows.append((n, int(model.exemplar_nodes.shape[0]), _stats("bayes filter", times)))
    return rows
