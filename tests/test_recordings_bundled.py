"""The bundled recordings match recordings/README.md's table, and the real-log ones regenerate bit-exact."""

from __future__ import annotations

import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from schemas.recording import recording_info, recording_length_m

ROOT = Path(__file__).resolve().parents[1]
RECORDINGS = ROOT / "recordings"
DATASETS = Path(os.environ.get("DATASETS", "/work/shared/datasets"))
SLOW_TO_REGENERATE = {"intel.mcap", "infinite-corridor.mcap"}  # 3-5 s each: run with -m slow


def _table() -> list[dict[str, str]]:
    lines = (RECORDINGS / "README.md").read_text().splitlines()
    header = next(i for i, line in enumerate(lines) if line.startswith("| file |"))
    names = [c.strip() for c in lines[header].strip("|").split("|")]
    rows = []
    for line in lines[header + 2 :]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        assert len(cells) == len(names), f"README row has {len(cells)} cells, header {len(names)}: {line}"
        rows.append(dict(zip(names, cells, strict=True)))
    return rows


ROWS = _table()


def _file(row: dict[str, str]) -> str:
    return row["file"].strip("`")


def _command(row: dict[str, str]) -> list[str]:
    text = row["command"].strip("`")
    text = text.replace("$RADISH", str(DATASETS / "radish_corrected_carmen"))
    return shlex.split(text.replace("$OSM", str(DATASETS / "osm_roadmap_fixtures")))


def test_table_lists_every_bundled_file_and_the_script_runs_its_commands() -> None:
    listed = {_file(r) for r in ROWS}
    assert listed == {p.name for p in RECORDINGS.glob("*.mcap")}
    script = (RECORDINGS / "make_recordings.sh").read_text().replace('"', "")
    for row in ROWS:
        assert row["command"].strip("`") in script, f"make_recordings.sh does not run {row['command']}"


@pytest.mark.parametrize("row", ROWS, ids=_file)
def test_bundled_file_matches_its_table_row(row: dict[str, str]) -> None:
    path = RECORDINGS / _file(row)
    assert path.stat().st_size < 8e6, f"{path.name} is too big to bundle (keep bundled files under 8 MB)"
    info = recording_info(path)
    assert info["frames"] == int(row["frames"])
    assert info["beams"] == int(row["beams"])
    assert info["has_ground_truth"] == (row["ground truth"] == "yes")
    assert info["has_image"] == (row["image"] == "yes")
    # a fleet recording (several vehicles): length summed over the vehicles
    assert recording_length_m(path) == pytest.approx(float(row["length (m)"]), abs=0.051)


IMPORTED = [r for r in ROWS if r["command"].startswith("`hiermap import carmen")]


@pytest.mark.parametrize(
    "row",
    [pytest.param(r, marks=pytest.mark.slow) if _file(r) in SLOW_TO_REGENERATE else r for r in IMPORTED],
    ids=_file,
)
def test_real_log_recording_regenerates_byte_identical(row: dict[str, str], tmp_path: Path) -> None:
    argv = _command(row)
    source = Path(argv[3])
    if not source.is_file():
        pytest.skip(f"source log {source} not available")
    out = tmp_path / _file(row)
    argv[argv.index("-o") + 1] = str(out)
    run = subprocess.run([sys.executable, "-m", "services.cli", *argv[1:]], capture_output=True, text=True,
                         timeout=300, cwd=ROOT)
    assert run.returncode == 0, run.stderr
    assert out.read_bytes() == (RECORDINGS / _file(row)).read_bytes(), (
        f"{_file(row)} differs from a fresh import: run recordings/make_recordings.sh and commit"
    )
