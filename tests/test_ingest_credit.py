"""The ingest's credit window without zenoh: beliefs and skip markers acknowledge frames, bad
markers are counted and never advance the window, frames no stage could accept are dropped at load.

Samples are small stand-ins with the three attributes the callbacks read (key, payload, encoding).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from schemas import codec
from schemas import messages as m
from schemas.keys import Keys
from schemas.recording import read_frames
from services.ingest import IngestSettings, IngestStage, wire_frames

ACES = str(Path(__file__).resolve().parents[1] / "recordings" / "aces.mcap")


class _Bytes:
    def __init__(self, data: bytes):
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


@dataclasses.dataclass
class FakeSample:
    key_expr: str
    payload: Any
    encoding: str


def sample(key: str, msg: Any) -> FakeSample:
    return FakeSample(key, _Bytes(codec.encode(msg)), codec.encoding_string(type(msg)))


def marker(service: str, seq: int, vehicle: str = "ugv1") -> m.Diagnostics:
    return m.Diagnostics(vehicle=vehicle, service=service, seq=seq, stamp_s=0.0, rejected={"stage": 1})


@pytest.fixture(scope="module")
def stage() -> IngestStage:
    return IngestStage(IngestSettings(replay=ACES, limit=40), Keys("hiermap", "ugv1"))


def test_beliefs_and_skip_markers_acknowledge_frames(stage: IngestStage) -> None:
    keys = stage.keys
    assert stage._done_count() == 0
    for seq in range(10, 20):  # the segmenter dropped 10..19 before any belief came back
        stage._on_skip(sample(keys.skip("segmentation"), marker("segmentation", seq)))
    assert stage._done_count() == 10 and stage.skipped_all == set(range(10, 20))
    stage._on_skip(sample(keys.skip("segmentation"), marker("segmentation", 12)))  # again: counted once
    assert len(stage.skipped_all) == 10
    stage._on_belief(sample(keys.belief, _belief(9)))
    assert stage.acked == 9 and stage._done_count() == 20  # 0..9 by belief, 10..19 by markers
    stage._on_belief(sample(keys.belief, _belief(25)))
    assert stage._done_count() == 26 and stage.skipped_above == set()


def test_the_pipeline_is_filled_when_a_tenth_of_the_frames_is_acked() -> None:
    """The start of the steady-state rate (diag steady_ms / steady_frames): the first time a tenth of
    the frames is acknowledged, with the count then (a batch may jump past the tenth); set once."""
    st = IngestStage(IngestSettings(replay=ACES, limit=40), Keys("hiermap", "ugv1"))
    assert st.fill_count == 4 and st.filled is None
    st._on_belief(sample(st.keys.belief, _belief(st.seqs[2])))  # 3 of 40 acked
    assert st.filled is None
    st._on_belief(sample(st.keys.belief, _belief(st.seqs[6])))  # 7: past the tenth at once
    assert st.filled is not None and st.filled[1] == 7
    first = st.filled
    st._on_skip(sample(st.keys.skip("segmentation"), marker("segmentation", st.seqs[30])))
    st._on_belief(sample(st.keys.belief, _belief(st.seqs[20])))
    assert st.filled == first


def test_bad_or_foreign_markers_never_release_credit(stage: IngestStage) -> None:
    keys = stage.keys
    before, rejected = stage._done_count(), dict(stage.rejected)
    stage._on_skip(sample(keys.skip("verify"), marker("verify", 30)))  # off the belief path: ignored
    stage._on_skip(sample(keys.skip("segmentation"), marker("segmentation", 31, vehicle="ugv9")))
    stage._on_skip(sample(keys.skip("segmentation"), marker("bayes", 32)))  # says another stage
    stage._on_skip(
        FakeSample(keys.skip("segmentation"), _Bytes(b"\x00junk"), codec.encoding_string(m.Diagnostics))
    )
    stage._on_skip(sample(keys.skip("segmentation"), marker("segmentation", 10_000)))  # not a frame of ours
    assert stage._done_count() == before
    assert stage.rejected.get("invalid", 0) == rejected.get("invalid", 0) + 2
    assert stage.rejected.get("decode", 0) == rejected.get("decode", 0) + 1


def test_frames_no_stage_could_accept_are_dropped_at_load() -> None:
    frames = list(read_frames(ACES))[:6]
    nan = dataclasses.replace(frames[2], odom_delta=np.array([np.nan, 0.0, 0.0]))
    narrow = dataclasses.replace(frames[3], ranges_m=frames[3].ranges_m[:90])
    again = dataclasses.replace(frames[4], seq=frames[1].seq)  # seq not above the previous one
    kept, dropped = wire_frames([frames[0], frames[1], nan, narrow, again, frames[5]], "ugv1")
    assert [f.seq for f in kept] == [frames[0].seq, frames[1].seq, frames[5].seq] and dropped == 3


def _belief(seq: int) -> m.Belief:
    from hiermap.types import Belief

    core = Belief(seq=seq, node_id=0, submap_id=0, prob=1.0, p_unmapped=0.0, relocalized=False)
    return m.Belief.from_core(core, vehicle="ugv1")
