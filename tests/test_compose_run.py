"""`hiermap compose-run deploy/docker-compose.yml` end to end: the deployed fleet (router with the
deployed auth + ACL, UAV, two UGVs with five stages and a recorder each) as 14 local processes.

The replay is cut to the first 40 frames with HIERMAP_LIMIT (an ingest setting from the
environment, which compose-run passes through to every process). Completion is compose-run's own
condition (ingest's done diag + a belief for the last frame, seen as the operator); the journals
the recorders wrote into the `journals` volume show what crossed the access-controlled router.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from schemas.recording import recording_info

pytestmark = pytest.mark.zenoh
REPO = Path(__file__).resolve().parents[1]
FRAMES = 40


def test_deployed_fleet_runs_to_completion_as_local_processes(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if not k.endswith("_RECORDING")}
    env["HIERMAP_LIMIT"] = str(FRAMES)
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.cli",
            "compose-run",
            "deploy/docker-compose.yml",
            "--timeout",
            "150",
            "--run-dir",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=env,
        timeout=240,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "compose-run: complete" in out.stdout
    seen = dict(re.findall(r"(ugv\d): replay done up to seq (\d+), last belief seq \d+", out.stdout))
    assert set(seen) == {"ugv1", "ugv2"}
    for vehicle in ("ugv1", "ugv2"):
        info = recording_info(tmp_path / "volumes" / "journals" / f"{vehicle}.mcap")
        channels = info["channels"]
        for stream in ("frame", "label", "eigen/frame", "belief"):
            assert channels[f"hiermap/{vehicle}/{stream}"]["count"] == FRAMES, (vehicle, stream)
        assert channels["hiermap/uav/uav1/image"]["count"] == 1  # the UAV's image crossed the ACL router
        assert int(seen[vehicle]) == FRAMES - 1  # jungle.mcap's seqs start at 0
    # every process was stopped: nothing of this run is left listening or running
    logs = sorted(p.name for p in (tmp_path / "logs").iterdir())
    assert len(logs) == 14 and "router.log" in logs
    assert not re.search(r"exit None", out.stdout)
    leftovers = []
    for proc in Path("/proc").iterdir():
        try:
            cmdline = (proc / "cmdline").read_bytes().decode(errors="replace")
            environ = (proc / "environ").read_bytes().decode(errors="replace")
        except OSError:  # not a process, or gone, or not ours to read
            continue
        if str(tmp_path) in cmdline or str(tmp_path) in environ:
            leftovers.append(cmdline.replace("\0", " "))
    assert not leftovers, leftovers
