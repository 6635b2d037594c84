"""HierMapper is exactly the composition of the three stages; configs; bad frames at the pipeline level."""

from __future__ import annotations

import numpy as np
import pytest

from hiermap.bayes import TopologicalFilter
from hiermap.benchmarks.synthetic import loop_frames
from hiermap.eigenspace import Eigenspace
from hiermap.pipeline import HierMapper, PipelineConfig, run_batch
from hiermap.segmentation import FrameRejected, Segmenter
from hiermap.types import Frame


def _same(a: object, b: object) -> None:
    if isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b)
    elif hasattr(a, "__dataclass_fields__"):
        for k in a.__dataclass_fields__:
            _same(getattr(a, k), getattr(b, k))
    elif isinstance(a, tuple):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _same(x, y)
    else:
        assert a == b


def test_hiermapper_equals_manual_composition() -> None:
    frames = loop_frames(n_laps=2, n_beams=91, seed=3, length_m=40, width_m=24)
    cfg = PipelineConfig()
    seg, es = Segmenter(cfg.segmentation), Eigenspace(cfg.eigenspace, cfg.alignment)
    tf = TopologicalFilter(cfg.bayes)
    outs = run_batch(frames, cfg)
    assert sum(o.model is not None for o in outs) > 3
    for f, o in zip(frames, outs, strict=True):
        label = seg.step(f)
        eig, model = es.step(f, label)
        belief, events = tf.step(label, eig, model)
        _same(o.label, label)
        _same(o.eigenframe, eig)
        _same(o.belief, belief)
        _same(o.loop_events, events)
        assert (o.model is None) == (model is None)
        if model is not None:
            _same(o.model, model)


def test_config_defaults_and_json_round_trip() -> None:
    cfg = PipelineConfig()
    again = PipelineConfig.model_validate_json(cfg.model_dump_json())
    assert again == cfg
    with pytest.raises(ValueError):
        PipelineConfig.model_validate({"bayes": {"observation_model": "nope"}})
    with pytest.raises(ValueError):
        PipelineConfig.model_validate({"segmentation": {"node_length_m": -1}})


def test_bad_frames_in_the_stream() -> None:
    frames = loop_frames(n_laps=1, n_beams=91, seed=4, length_m=30, width_m=20)[:40]
    dup = frames[10]
    odd = Frame(11, 1.1, np.ones(45, np.float32), -1.5, 0.07, 30.0, np.zeros(3))
    stream = frames[:11] + [dup, odd] + frames[11:]
    with pytest.raises(FrameRejected):
        run_batch(stream)
    clean = run_batch(frames)
    skipped = run_batch(stream, skip_rejected=True)
    assert len(skipped) == len(clean)
    for a, b in zip(clean, skipped, strict=True):
        _same(a.belief, b.belief)
    mapper = HierMapper()
    for f in frames[:5]:
        mapper.step(f)
    with pytest.raises(FrameRejected):
        mapper.step(frames[2])
    assert mapper.step(frames[5]).label.seq == 5
