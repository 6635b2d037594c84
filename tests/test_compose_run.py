"""`hiermap compose-run deploy/docker-compose.yml` end to end: the deployed fleet (router with the
deployed auth + ACL, UAV, two UGVs with five stages and a recorder each, and UGV 2's crossloc) as
15 local processes.

The replay is cut to the first 40 frames with HIERMAP_LIMIT (an ingest setting from the
environment, which compose-run passes through to every process). Completion is compose-run's own
condition (ingest's done diag + a belief for the last frame, seen as the operator); the journals
the recorders wrote into the `journals` volume show what crossed the access-controlled router.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from schemas.recording import recording_info

pytestmark = pytest.mark.zenoh
REPO = Path(__file__).resolve().parents[1]
FRAMES = 40


def _compose_run(run_dir: Path, *files: str, frames: int = FRAMES, **env: str) -> subprocess.CompletedProcess:
    full = {k: v for k, v in os.environ.items() if not k.endswith("_RECORDING")}
    full |= {"HIERMAP_LIMIT": str(frames), **env}
    argv = [
        sys.executable,
        "-m",
        "services.cli",
        "compose-run",
        *files,
        "--timeout",
        "150",
        "--run-dir",
        str(run_dir),
    ]
    return subprocess.run(argv, capture_output=True, text=True, cwd=REPO, env=full, timeout=240)


def test_deployed_fleet_runs_to_completion_as_local_processes(tmp_path: Path) -> None:
    out = _compose_run(tmp_path, "deploy/docker-compose.yml")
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
    assert len(logs) == 15 and "router.log" in logs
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


TLS = ("deploy/docker-compose.yml", "deploy/docker-compose.tls.yml")


@pytest.mark.slow  # ~25 s: the same fleet as above, over mutual TLS (TLS itself: tests/test_acl_tls.py)
@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI")
def test_tls_override_runs_the_fleet_over_mutual_tls(tmp_path: Path) -> None:
    certs = tmp_path / "certs"
    subprocess.run(
        ["sh", str(REPO / "deploy" / "tls" / "make-certs.sh"), str(certs)], check=True, capture_output=True
    )
    out = _compose_run(tmp_path / "run", *TLS, frames=20, HIERMAP_CERTS=str(certs))
    assert out.returncode == 0, out.stdout + out.stderr
    assert "ugv1: replay done up to seq 19, last belief seq 19" in out.stdout
    router = json_config(tmp_path / "run" / "zenoh" / "router-router.json5")
    assert router["listen"]["endpoints"][0].startswith("tls/127.0.0.1:")
    assert router["transport"]["link"]["tls"]["enable_mtls"] is True
    assert router["transport"]["link"]["tls"]["listen_private_key"] == str(certs / "router.key")
    info = recording_info(tmp_path / "run" / "volumes" / "journals" / "ugv2.mcap")
    assert info["channels"]["hiermap/ugv2/belief"]["count"] == 20


def test_tls_override_without_certificates_fails_fast_with_the_routers_reason(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    out = _compose_run(tmp_path / "run", *TLS, HIERMAP_CERTS=str(tmp_path / "empty"))
    assert out.returncode == 2
    assert "could not reach the router" in out.stderr and "private key file" in out.stderr


def json_config(path: Path) -> dict:
    return json.loads(path.read_text())
