"""`schemas.base.trusted`: a service's own outputs built without the contract checks must be the same
messages and the same codec bytes as validated ones, and a bad value must still be caught by the
receiving boundary (decode)."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_schemas import core_examples  # the same core objects as the round-trip tests

from schemas import codec
from schemas import messages as m
from schemas.base import WireMessage, trusted
from schemas.errors import DecodeError, MessageError

RECORDINGS = Path(__file__).resolve().parents[1] / "recordings"


def same_message(a: WireMessage, b: WireMessage) -> None:
    assert a == b
    assert codec.encode(a) == codec.encode(b)
    assert a.__pydantic_fields_set__ == b.__pydantic_fields_set__
    for name, value in a.__dict__.items():
        assert type(b.__dict__[name]) is type(value), name
        if isinstance(value, np.ndarray):
            assert b.__dict__[name].flags.c_contiguous


def both(cls: type[WireMessage], obj: Any, **kw: Any) -> tuple[WireMessage, WireMessage]:
    checked = cls.from_core(obj, **kw)
    with trusted():
        fast = cls.from_core(obj, **kw)
    return checked, fast


@pytest.mark.parametrize("name", sorted(core_examples()))
def test_trusted_from_core_is_the_validated_message(name: str) -> None:
    obj = core_examples()[name]
    same_message(*both(getattr(m, name), obj, **({"vehicle": "uav1"} if name == "GeoImage" else {})))


def test_trusted_outputs_of_a_real_run_are_byte_identical() -> None:
    """The hot stages' outputs on 300 Intel frames (numpy scalars from the core included)."""
    from hiermap.pipeline import PipelineConfig, run_batch
    from schemas.recording import read_frames

    frames = list(read_frames(str(RECORDINGS / "intel.mcap")))[:300]
    cfg = PipelineConfig.model_validate({"verify": {"enabled": False}})
    outs = run_batch(frames, cfg, skip_rejected=True)
    seen: dict[str, int] = {}
    for o in outs:
        pairs: list[tuple[type[WireMessage], Any]] = [(m.Label, o.label), (m.EigenFrame, o.eigenframe),
                                                      (m.Belief, o.belief)]
        pairs += [(m.LoopEvent, e) for e in o.loop_events]
        pairs += [(m.EigenModel, o.model)] if o.model is not None else []
        for cls, obj in pairs:
            same_message(*both(cls, obj, vehicle="ugv1"))
            seen[cls.__name__] = seen.get(cls.__name__, 0) + 1
    assert seen["Label"] == len(outs) and seen["EigenModel"] >= 5 and seen.get("LoopEvent", 0) >= 1


def test_trusted_skips_the_contract_but_decode_rejects_the_bytes() -> None:
    bad = dict(vehicle="ugv1", seq=3, submap_id=0, node_id=0, submap_shift=False, node_shift=False,
               shift_reason="", delta_app=0.0, delta_heading_rad=0.0, travelled_m=float("nan"),
               odom_pose=np.zeros(3))
    with pytest.raises(MessageError, match="travelled_m"):
        m.Label(**bad)
    with trusted():
        label = m.Label(**bad)
    with pytest.raises(DecodeError, match="travelled_m"):
        codec.decode(codec.encode(label), m.Label)


def test_trusted_still_rejects_missing_extra_and_mistyped_fields() -> None:
    good: dict[str, Any] = dict(vehicle="ugv1", seq=3, model_version=1, w=np.zeros(4))
    with trusted():
        assert m.EigenFrame(**good).w.dtype == np.float64
        assert type(m.EigenFrame(**{**good, "seq": np.int64(4)}).seq) is int
        with pytest.raises(MessageError, match=r"EigenFrame\.w: Field required"):
            m.EigenFrame(**{k: v for k, v in good.items() if k != "w"})
        with pytest.raises(MessageError, match=r"EigenFrame\.colour: Extra inputs"):
            m.EigenFrame(**good, colour=1)
        with pytest.raises(MessageError, match=r"EigenFrame\.seq"):
            m.EigenFrame(**{**good, "seq": 2.5})
        with pytest.raises(MessageError, match=r"EigenFrame\.vehicle: expected a string"):
            m.EigenFrame(**{**good, "vehicle": 7})
        with pytest.raises(MessageError, match=r"EigenFrame\.w"):
            m.EigenFrame(**{**good, "w": np.array(["a", "b"])})


def test_trusted_is_per_thread_nests_and_ends() -> None:
    bad = dict(vehicle="ugv1", seq=-1, model_version=1, w=np.zeros(2))
    errors: list[BaseException] = []

    def other_thread() -> None:
        try:
            m.EigenFrame(**bad)
        except MessageError as exc:
            errors.append(exc)

    with trusted():
        t = threading.Thread(target=other_thread)
        t.start()
        t.join()
        with trusted():
            m.EigenFrame(**bad)
        m.EigenFrame(**bad)  # still trusted after the inner block
    assert len(errors) == 1  # the other thread validated
    with pytest.raises(MessageError, match="seq"):
        m.EigenFrame(**bad)


def test_trusted_default_factories_give_fresh_values() -> None:
    with trusted():
        a = m.Diagnostics(vehicle="ugv1", service="x", seq=0, stamp_s=0.0)
        b = m.Diagnostics(vehicle="ugv1", service="x", seq=0, stamp_s=0.0)
    assert a.counters == {} and a.counters is not b.counters
    same_message(m.Diagnostics(vehicle="ugv1", service="x", seq=0, stamp_s=0.0), a)
    assert codec.decode(codec.encode(a), m.Diagnostics) == a
    given: dict[str, Any] = dict(vehicle="ugv1", seq=1, node_id=0, submap_id=0, prob=1.0, p_unmapped=0.0,
                                 relocalized=False, topk_node_ids=np.zeros(0, np.int64),
                                 topk_probs=np.zeros(0))
    with trusted():
        belief = m.Belief(**given)
    same_message(m.Belief(**given), belief)
