"""More consecutive rejected frames than the ingest's credit window: the replay still completes.

A rejected frame gets no belief, so the window (256 frames beyond the newest belief) used to stall
the ingest after 256 consecutive rejections. Now the stage that drops a seq publishes a skip marker
(`<p>/<v>/skip/<stage>`) and the ingest counts it as acknowledged. The bad recording is made here
with the project's writer: 40 ACES frames, 300 frames whose odometry step (100 m) exceeds the
segmenter's `max_step_m`, one frame with another beam count (dropped by the ingest at load time:
downstream guards would reject it before the joiner), then 60 more ACES frames; the distributed
outputs must equal `run_batch(skip_rejected=True)` on the same file, with every rejection counted once.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from schemas.recording import RecordingWriter, read_frames, read_messages
from services.catalog import PIPELINE
from services.compare import diff_outputs, recorded_messages
from services.launcher import start_system
from services.observe import collect_status

pytestmark = pytest.mark.zenoh
ACES = str(Path(__file__).resolve().parents[1] / "recordings" / "aces.mcap")
N_BEFORE, N_BAD, N_AFTER = 40, 300, 60  # N_BAD > the default --window (256)


def write_bad_recording(path: Path) -> None:
    """Good frames, then N_BAD consecutive frames the segmenter rejects, then good frames again."""
    good = list(read_frames(ACES))[: N_BEFORE + N_AFTER]
    template = good[N_BEFORE - 1]
    bad = [
        dataclasses.replace(template, odom_delta=np.array([100.0, 0.0, 0.0]), gt_pose=None)
        for _ in range(N_BAD)
    ]
    narrow = dataclasses.replace(template, ranges_m=template.ranges_m[:90])
    frames = good[:N_BEFORE] + bad + [narrow] + good[N_BEFORE:]
    with RecordingWriter(
        path, vehicle="ugv1", foxglove=False, metadata={"source": "test: rejected run"}
    ) as w:
        for seq, frame in enumerate(frames):
            w.write_frame(dataclasses.replace(frame, seq=seq, stamp_s=100.0 + 0.1 * seq))


def test_more_consecutive_rejections_than_the_window_replay_to_completion(
    tmp_path, offline_reference
) -> None:
    rec = tmp_path / "rejected.mcap"
    write_bad_recording(rec)
    n = N_BEFORE + N_BAD + N_AFTER  # published: every frame but the narrow one
    ref = offline_reference(str(rec), None)
    assert len(ref["belief"]) == N_BEFORE + N_AFTER  # offline drops exactly the bad frames
    out = tmp_path / "dist.mcap"
    extra = lambda name, vehicle: ["-o", str(out)] if name == "recorder" else []  # noqa: E731
    with start_system(["ugv1"], log_dir=tmp_path / "logs", extra=extra) as system:
        # the default window (256) and --rate max: the ingest runs into the window inside the bad run
        system.start_service("ingest", "ugv1", ["--replay", str(rec), "--wait-for", ",".join(PIPELINE)])
        system.wait_recorded({k: len(v) for k, v in ref.items()}, deadline_s=90.0)
        diag = {k: e["diag"] for k, e in collect_status(system.session, "hiermap").items() if e["diag"]}
    ingest, seg = diag["ugv1/ingest"], diag["ugv1/segmentation"]
    assert ingest.counters["published_frames"] == n and ingest.counters["skipped_frames"] == N_BAD
    assert ingest.counters["dropped_frames"] == 1
    assert seg.rejected == {"stage": N_BAD} and seg.counters["published_skip"] == N_BAD
    assert seg.counters["processed"] == n
    assert diag["ugv1/bayes"].counters["processed"] == N_BEFORE + N_AFTER
    assert diag["ugv1/eigenspace"].counters["skipped"] == N_BAD  # the label chain jumps over them
    markers = [msg for _k, _s, msg in read_messages(str(out), keys=["hiermap/ugv1/skip/segmentation"])]
    assert sorted(m.seq for m in markers) == list(range(N_BEFORE, N_BEFORE + N_BAD))
    assert diff_outputs(ref, recorded_messages(str(out))) == []
