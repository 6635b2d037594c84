"""Salvaging damaged recordings: a truncated or corrupted file gives back exactly its readable part."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_recording import assert_frames_equal, synthetic_frames

from schemas.errors import RecordingError
from schemas.recording import RecordingWriter, read_frames, read_metadata, recording_info, recover_recording


@pytest.fixture(scope="module")
def original(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list]:
    path = tmp_path_factory.mktemp("orig") / "long.mcap"
    frames = synthetic_frames(300, beams=1081, seed=4)  # ~4 MB uncompressed: several 1 MiB chunks
    with RecordingWriter(path, metadata={"source": "synthetic"}) as rec:
        for f in frames:
            rec.write_frame(f)
    return path, frames


def _chunk_offsets(path: Path) -> list[tuple[int, int]]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return sorted((c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes)


def test_truncated_file_recovers_an_exact_prefix(tmp_path: Path, original: tuple[Path, list]) -> None:
    path, frames = original
    assert len(_chunk_offsets(path)) >= 3
    cut = tmp_path / "cut.mcap"
    data = path.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(RecordingError, match="hiermap recover"):
        recording_info(cut)
    fixed = tmp_path / "fixed.mcap"
    result = recover_recording(cut, fixed)
    assert result["truncated"] and result["messages_dropped"] == 0 and result["chunks_skipped"] == 0
    got = list(read_frames(fixed))
    assert 0 < len(got) < len(frames)
    for a, b in zip(frames, got, strict=False):
        assert_frames_equal(a, b)
    meta = read_metadata(fixed)
    assert meta["hiermap"]["source"] == "synthetic"
    assert meta["hiermap.recovery"]["messages_kept"] == str(result["messages_kept"])
    assert recording_info(fixed)["channels"]["/ugv1/scan"]["count"] == len(got)


def test_corrupt_chunk_is_skipped_and_the_rest_kept(tmp_path: Path, original: tuple[Path, list]) -> None:
    path, frames = original
    offsets = _chunk_offsets(path)
    start, length = offsets[1]
    data = bytearray(path.read_bytes())
    data[start + length // 2] ^= 0xFF  # inside the compressed records of the second chunk
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(data))
    result = recover_recording(bad, tmp_path / "fixed.mcap")
    assert result["chunks_skipped"] == 1 and not result["truncated"]
    got = list(read_frames(tmp_path / "fixed.mcap"))
    by_seq = {f.seq: f for f in frames}
    assert 0 < len(got) < len(frames) and len({f.seq for f in got}) == len(got)
    for f in got:
        assert_frames_equal(by_seq[f.seq], f)
    missing = sorted(set(by_seq) - {f.seq for f in got})
    assert missing == list(range(missing[0], missing[-1] + 1))  # one contiguous lost stretch


def test_intact_file_is_copied_whole(tmp_path: Path, original: tuple[Path, list]) -> None:
    path, frames = original
    result = recover_recording(path, tmp_path / "copy.mcap")
    assert not result["truncated"] and result["messages_dropped"] == 0
    assert result["messages_kept"] == recording_info(path)["messages"]
    assert len(list(read_frames(tmp_path / "copy.mcap"))) == len(frames)


def test_unrecoverable_inputs(tmp_path: Path, original: tuple[Path, list]) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(np.random.default_rng(0).bytes(5000))
    with pytest.raises(RecordingError, match="nothing readable"):
        recover_recording(junk, tmp_path / "out.mcap")
    with pytest.raises(RecordingError, match="another file"):
        recover_recording(original[0], original[0])
    with pytest.raises(RecordingError, match="no such recording"):
        recover_recording(tmp_path / "absent.mcap", tmp_path / "out.mcap")
