"""Smoke test of `hiermap bench core` (quick sizes) and its one-line error on bad options."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path


def test_bench_core_quick(tmp_path: Path) -> None:
    out = tmp_path / "core.json"
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "services.cli", "bench", "core", "--quick", "--memory-frames", "0"]
    cmd += ["--json", str(out)]
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert res.returncode == 0, res.stderr
    assert "eigenspace rebuild" in res.stdout
    data = json.loads(out.read_text())
    assert {s["name"] for s in data["step"]} >= {"segmentation", "eigenspace", "bayes filter"}
    assert all(s["median_ms"] > 0 for s in data["step"]) and len(data["rebuild"]) == 2


def test_bench_core_bad_option() -> None:
    res = subprocess.run([sys.executable, "-m", "services.cli", "bench", "core", "--stored", "ten"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "--stored" in res.stderr


def test_bench_hops_traces_every_hop_of_a_short_replay() -> None:
    """`hiermap bench hops` end to end: a real router and stages, 60 ACES frames at 100 Hz; every hop
    of frame → belief is traced for the frames that went through, with p50 ≤ p90."""
    import pytest

    pytest.importorskip("zenoh")
    cmd = [sys.executable, "-m", "services.cli", "bench", "hops", "recordings/aces.mcap", "--hz", "100",
           "--frames", "60", "--json"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300,
                         env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    assert res.returncode == 0, res.stderr[-2000:]
    data = json.loads(res.stdout[res.stdout.index("{"):])
    assert data["hops"], data
    for name, p50, p90, n in data["hops"]:
        assert 0 < n <= 60 and 0 <= p50 <= p90, (name, p50, p90, n)
    assert max(n for *_, n in data["hops"]) >= 50
