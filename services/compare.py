"""Compare the distributed outputs (a recorder MCAP) with the offline pipeline (`run_batch`).

`offline_messages` runs `hiermap.pipeline.run_batch` and converts its outputs to wire messages per
key; `recorded_messages` reads the same keys from an MCAP; `diff_outputs` says what differs (empty
list = identical, bit-exact through the codec). Used by the determinism/recovery tests and by
`hiermap bench pipeline`. Run the offline side with the same BLAS threading as the services
(`services.launcher.child_env`): multi-threaded BLAS may round differently.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Any

from schemas import messages as m
from schemas.keys import Keys

STREAMS = ("label", "eigen/frame", "eigen/model", "belief", "loop", "verify")


def offline_messages(
    recording: str, vehicle: str = "ugv1", limit: int | None = None, pipeline_config: Any = None
) -> dict[str, list[Any]]:
    from hiermap.pipeline import PipelineConfig, run_batch
    from schemas.recording import read_frames

    frames = list(read_frames(recording))
    if limit:
        frames = frames[:limit]
    outs = run_batch(frames, pipeline_config or PipelineConfig(), skip_rejected=True)
    res: dict[str, list[Any]] = defaultdict(list)
    for o in outs:
        res["label"].append(m.Label.from_core(o.label, vehicle=vehicle))
        if o.model is not None:
            res["eigen/model"].append(m.EigenModel.from_core(o.model, vehicle=vehicle))
        res["eigen/frame"].append(m.EigenFrame.from_core(o.eigenframe, vehicle=vehicle))
        res["loop"].extend(m.LoopEvent.from_core(e, vehicle=vehicle) for e in o.loop_events)
        res["belief"].append(m.Belief.from_core(o.belief, vehicle=vehicle))
        if o.verification is not None:  # None when the pipeline config disables verify
            res["verify"].append(m.Verification.from_core(o.verification, vehicle=vehicle))
    return dict(res)


def recorded_messages(path: str, vehicle: str = "ugv1", prefix: str = "hiermap") -> dict[str, list[Any]]:
    from schemas.recording import read_messages

    keys = Keys(prefix, vehicle)
    res: dict[str, list[Any]] = defaultdict(list)
    for key, _stamp, msg in read_messages(path, keys=[f"{keys.base}/{s}" for s in STREAMS]):
        res[key[len(keys.base) + 1 :]].append(msg)
    for msgs in res.values():
        msgs.sort(key=lambda x: x.seq)  # stable: events of one seq keep their order
    return dict(res)


def diff_outputs(
    a: dict[str, list[Any]], b: dict[str, list[Any]], streams: tuple[str, ...] = STREAMS
) -> list[str]:
    problems = []
    for s in streams:
        x, y = a.get(s, []), b.get(s, [])
        if len(x) != len(y):
            problems.append(f"{s}: {len(x)} vs {len(y)} messages")
            continue
        for i, (p, q) in enumerate(zip(x, y, strict=True)):
            if p != q:
                problems.append(f"{s}[{i}] (seq {p.seq}) differs: {p!r:.200} vs {q!r:.200}")
                break
    return problems


def write_offline(recording: str, out: str, vehicle: str = "ugv1", limit: int | None = None) -> None:
    """Write `offline_messages` into an MCAP (same keys as the recorder) — run it in a process with
    the services' BLAS threading: `python -m services.compare REC OUT [LIMIT]`."""
    from schemas.recording import RecordingWriter

    keys = Keys("hiermap", vehicle)
    with RecordingWriter(out, vehicle=vehicle, foxglove=False) as w:
        for stream, msgs in offline_messages(recording, vehicle, limit).items():
            for msg in msgs:
                w.write_message(f"{keys.base}/{stream}", msg, float(msg.seq))


if __name__ == "__main__":
    import sys

    write_offline(sys.argv[1], sys.argv[2], limit=int(sys.argv[3]) if len(sys.argv) > 3 else None)
