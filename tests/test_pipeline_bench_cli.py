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
    res = subprocess.run([sys.executable, "-m", "services.cli", "bench", "core", "--stored", "1000,0"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "--stored: 0 stored frames is too few" in res.stderr, res.stderr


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


def test_process_cpu_counts_this_process_and_nothing_for_a_gone_pid() -> None:
    """`process_cpu_s` reads user + system CPU from /proc/<pid>/stat: it grows while this process
    computes (clock ticks: wait on the condition with a deadline) and is NaN for a pid that is gone."""
    import math
    import time

    from services.bench import cpu_per_frame, process_cpu_s

    t0 = process_cpu_s(os.getpid())
    deadline = time.monotonic() + 30
    while process_cpu_s(os.getpid()) <= t0 and time.monotonic() < deadline:
        sum(range(10_000))
    assert process_cpu_s(os.getpid()) > t0
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    assert math.isnan(process_cpu_s(gone.pid))
    ms = cpu_per_frame({"a": 1.0, "b": 0.5}, {"a": 1.5, "b": 0.5, "c": 0.2}, frames=100)
    assert ms == {"a": 5.0, "b": 0.0, "c": 2.0}


def test_host_shares_split_the_machine_into_others_and_steal(tmp_path: Path) -> None:
    """`services.hoststat` from two synthetic /proc/stat readings: busy = user + nice + system + irq
    + softirq; what the measured processes did not use is `others`, as a share of CPUs × wall time;
    a machine without /proc/stat gives NaN, not a crash."""
    import dataclasses
    import math

    import pytest

    from services.hoststat import CLK_TCK, HostCpu, host_shares

    def reading(user: int, nice: int, steal: int, t_s: float) -> HostCpu:
        stat = tmp_path / "stat"
        stat.write_text(f"cpu  {user} {nice} 10 500 3 1 2 {steal} 0 0\ncpu0 0 0 0 0 0 0 0 0 0 0\n")
        return dataclasses.replace(HostCpu.read(str(stat)), n_cpus=2, t_s=t_s)

    a, b = reading(100, 50, 7, 0.0), reading(100 + 2 * CLK_TCK, 50 + CLK_TCK, 7 + CLK_TCK // 2, 2.0)
    assert a.busy_s == (100 + 50 + 10 + 1 + 2) / CLK_TCK
    shares = host_shares(a, b, ours_cpu_s=2.0)  # 3 s busy in 4 CPU·s, 2 of them ours
    assert shares == pytest.approx({"others_pct": 25.0, "steal_pct": 12.5, "wall_s": 2.0})
    assert host_shares(a, b, ours_cpu_s=5.0)["others_pct"] == 0.0  # tick rounding never goes below 0
    gone = HostCpu.read(str(tmp_path / "missing"))
    assert math.isnan(gone.busy_s) and math.isnan(host_shares(gone, gone, 0.0)["others_pct"])


def test_bench_pipeline_prints_the_cpu_table_of_every_process() -> None:
    """`hiermap bench pipeline` end to end on 80 ACES frames: the JSON carries the CPU ms per frame
    of every process of the --rate max run (router, each stage, the ingest, the launcher), summed
    without verify in the total."""
    import pytest

    pytest.importorskip("zenoh")
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "services.cli", "bench", "pipeline", "recordings/aces.mcap"]
    cmd += ["--limit", "80", "--latency-frames", "40", "--hz", "200", "--json"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert res.returncode == 0, res.stderr[-2000:]
    data = json.loads(res.stdout[res.stdout.index("{"):])
    cpu = data["throughput"]["cpu_ms_per_frame"]
    stages = ("segmentation", "eigenspace", "bayes", "lcai", "recorder", "verify")
    wanted = {"router", "launcher (observer)", "ugv1/ingest"} | {f"ugv1/{s}" for s in stages}
    assert wanted <= set(cpu), cpu
    assert all(v >= 0 for v in cpu.values()) and cpu["ugv1/eigenspace"] > 0, cpu
    total = data["throughput"]["cpu_ms_per_frame_total"]
    assert abs(total - sum(v for k, v in cpu.items() if k != "ugv1/verify")) < 1e-9
    for run in ("throughput", "latency"):  # the machine beside the system, in both runs
        host = data[run]["host"]
        assert 0 <= host["others_pct"] <= 100 and 0 <= host["steal_pct"] <= 100 and host["wall_s"] > 0


def test_bench_transport_times_a_burst_through_the_router() -> None:
    """`hiermap bench transport` end to end: the project's router, one subscriber process, one burst
    of 4 samples; every sample arrives with a positive latency, in put order; --set reaches the router
    and the clients; a bad --router-set or --set is a one-line error."""
    import pytest

    pytest.importorskip("zenoh")
    cmd = [sys.executable, "-m", "services.cli", "bench", "transport", "--subscribers", "2", "--samples", "4",
           "--size-bytes", "1000", "--repeat", "1", "--quiet-s", "0", "--json",
           "--router-set", "transport/link/tx/threads=2", "--set", "transport/shared_memory/enabled=true"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    data = json.loads(res.stdout[res.stdout.index("{"):])
    assert data["router_set"] == {"transport/link/tx/threads": 2, "transport/shared_memory/enabled": True}
    assert data["client_set"] == {"transport/shared_memory/enabled": True} and len(data["bursts"]) == 1
    (burst,) = data["bursts"]
    assert len(burst["put_ms"]) == 4 and len(burst["recv_ms"]) == 2
    for per_sub in burst["recv_ms"]:
        assert len(per_sub) == 4 and all(ms > 0 for ms in per_sub)
    for option in ("--router-set", "--set"):
        bad = subprocess.run([sys.executable, "-m", "services.cli", "bench", "transport", option, "x"],
                             capture_output=True, text=True, timeout=60)
        assert bad.returncode == 2 and f"{option} 'x': give KEY=JSON" in bad.stderr, bad.stderr
