"""`hiermap compose-run deploy/docker-compose.yml` end to end: the deployed fleet (router with the
deployed auth + ACL, UAV, two UGVs with five stages and a recorder each, UGV 2's crossloc and the
operator's scenario check) as 16 local processes, replaying the bundled two-route recordings/fleet.mcap
in full (UGV 2 enters UGV 1's roads in the second half of its route).

Completion is compose-run's own condition: ingest's done diag + a belief for the last frame, seen as
the operator, every frame journaled, and the `operator-check` service (`hiermap fleet-map` with
expectations and a deadline, as the operator) exited 0. The merged map it wrote and the journals the
recorders wrote into the `journals` volume show what crossed the access-controlled router.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from schemas.recording import read_messages, recording_info

pytestmark = pytest.mark.zenoh
REPO = Path(__file__).resolve().parents[1]
FLEET = REPO / "recordings" / "fleet.mcap"
FRAMES = recording_info(FLEET)["frames_by_vehicle"]  # {"ugv1": 539, "ugv2": 479}


def _compose_run(
    run_dir: Path, *files: str, frames: int | None = None, **env: str
) -> subprocess.CompletedProcess:
    full = {k: v for k, v in os.environ.items() if not k.endswith("_RECORDING")}
    full.pop("HIERMAP_LIMIT", None)
    full |= ({"HIERMAP_LIMIT": str(frames)} if frames else {}) | env
    argv = [sys.executable, "-m", "services.cli", "compose-run", *files, "--timeout", "240", "--run-dir",
            str(run_dir)]
    return subprocess.run(argv, capture_output=True, text=True, cwd=REPO, env=full, timeout=300)


def _journal(run_dir: Path, vehicle: str, stream: str) -> list:
    path = run_dir / "volumes" / "journals" / f"{vehicle}.mcap"
    return [msg for _k, _t, msg in read_messages(path, keys=[f"hiermap/{vehicle}/{stream}"])]


def test_deployed_fleet_scenario_relocalizes_ugv2_and_merges_in_the_image_frame(tmp_path: Path) -> None:
    from hiermap.lcai.configuration import ground_truth_origins

    out = _compose_run(tmp_path, "deploy/docker-compose.yml")
    assert out.returncode == 0, out.stdout + out.stderr
    assert "compose-run: complete" in out.stdout and re.search(r"operator-check\s+exit 0", out.stdout)
    seen = dict(re.findall(r"(ugv\d): replay done up to seq (\d+), last belief seq \d+", out.stdout))
    assert set(seen) == {"ugv1", "ugv2"}
    for vehicle, n in FRAMES.items():
        info = recording_info(tmp_path / "volumes" / "journals" / f"{vehicle}.mcap")
        channels = info["channels"]
        for stream in ("frame", "label", "eigen/frame", "belief", "verify"):
            assert channels[f"hiermap/{vehicle}/{stream}"]["count"] == n, (vehicle, stream)
        assert channels["hiermap/uav/uav1/image"]["count"] == 1  # the UAV's image crossed the ACL router
        assert int(seen[vehicle]) == n - 1  # the recording's seqs start at 0
    # the operator's check: what `hiermap fleet-map` answered once every expectation held
    merged = json.loads((tmp_path / "volumes" / "journals" / "fleet-map.json").read_text())
    assert merged["unmet"] == [] and merged["common_frame"] is True
    for vehicle, n in FRAMES.items():
        info = merged["vehicles"][vehicle]
        assert info["method"] == "lcai" and info["frame"] == "image", info  # registered to the UAV image
        assert info["last_frame_seq"] == info["map_seq"] == n - 1  # ... up to the vehicle's last frame
        assert merged["nodes"][vehicle]["seq"] == n - 1  # `hiermap query node` answered for the last frame
    # cross loops: confirmed by UGV 2's crossloc, naming nodes UGV 1 really has, as journaled on ugv2/loop
    ugv1_nodes = {lb.node_id for lb in _journal(tmp_path, "ugv1", "label")}
    cross = merged["cross_loops"]
    assert cross and all(c["vehicle"] == "ugv2" and c["matched_vehicle"] == "ugv1" for c in cross)
    assert all(c["matched_node"] in ugv1_nodes for c in cross)
    journaled = [(e.seq, e.matched_node) for e in _journal(tmp_path, "ugv2", "loop")
                 if e.matched_vehicle == "ugv1" and e.kind == "confirmed"]
    assert sorted((c["seq"], c["matched_node"]) for c in cross) == sorted(journaled)
    # ... and each is the right place: the named UGV 1 node holds a frame within 5 m of UGV 2's (§7, r = 5)
    gt1 = {}
    for f, lb in zip(_journal(tmp_path, "ugv1", "frame"), _journal(tmp_path, "ugv1", "label"), strict=True):
        gt1.setdefault(lb.node_id, []).append(f.to_core().gt_pose[:2])
    gt2 = {f.seq: f.to_core().gt_pose[:2] for f in _journal(tmp_path, "ugv2", "frame")}
    for c in cross:
        nearest = np.hypot(*(np.array(gt1[c["matched_node"]]) - gt2[c["seq"]]).T).min()
        assert nearest < 5.0, (c, nearest)
    # the merged map is in the image's (= the simulator's world) frame: each vehicle's submap origins
    # lie within a few metres of where that vehicle really was
    for vehicle in FRAMES:
        frames = [f.to_core() for f in _journal(tmp_path, vehicle, "frame")]
        labels = [lb.to_core() for lb in _journal(tmp_path, vehicle, "label")]
        gt = ground_truth_origins(frames, labels)
        poses = np.array([r["pose"] for r in merged["submaps"] if r["vehicle"] == vehicle])
        assert poses.shape == gt.shape
        rms = float(np.sqrt(np.mean(np.sum((poses[:, :2] - gt[:, :2]) ** 2, axis=1))))
        assert rms < 5.0, (vehicle, rms)
    # every process was stopped: nothing of this run is left listening or running
    logs = sorted(p.name for p in (tmp_path / "logs").iterdir())
    assert len(logs) == 18 and "router.log" in logs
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


@pytest.mark.slow  # ~60 s: the same fleet as above, over mutual TLS (TLS itself: tests/test_acl_tls.py)
@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI")
def test_tls_override_runs_the_fleet_over_mutual_tls(tmp_path: Path) -> None:
    certs = tmp_path / "certs"
    subprocess.run(
        ["sh", str(REPO / "deploy" / "tls" / "make-certs.sh"), str(certs)], check=True, capture_output=True
    )
    out = _compose_run(tmp_path / "run", *TLS, HIERMAP_CERTS=str(certs))
    assert out.returncode == 0, out.stdout + out.stderr
    last = FRAMES["ugv1"] - 1
    assert f"ugv1: replay done up to seq {last}, last belief seq {last}" in out.stdout
    assert re.search(r"operator-check\s+exit 0", out.stdout)  # the scenario's check, over mutual TLS
    router = json_config(tmp_path / "run" / "zenoh" / "router-router.json5")
    assert router["listen"]["endpoints"][0].startswith("tls/127.0.0.1:")
    assert router["transport"]["link"]["tls"]["enable_mtls"] is True
    assert router["transport"]["link"]["tls"]["listen_private_key"] == str(certs / "router.key")
    info = recording_info(tmp_path / "run" / "volumes" / "journals" / "ugv2.mcap")
    assert info["channels"]["hiermap/ugv2/belief"]["count"] == FRAMES["ugv2"]


def test_tls_override_without_certificates_fails_fast_with_the_routers_reason(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    out = _compose_run(tmp_path / "run", *TLS, HIERMAP_CERTS=str(tmp_path / "empty"))
    assert out.returncode == 2
    assert "could not reach the router" in out.stderr and "private key file" in out.stderr


def json_config(path: Path) -> dict:
    return json.loads(path.read_text())
