"""What else the machine did during a bench run: CPU used by processes outside the measured system,
and time the hypervisor stole from this VM, both from `/proc/stat` (Linux).

Why: the pipeline's frames/s on a 2-core machine is bounded by CPU, so a figure taken while a
neighbour process ran (a test suite, another evaluation) or while the host descheduled the VM says
little about the code. The bench prints these shares beside its figures so a reader can tell a quiet
run from a busy one (docs/services.md, "Reading a bench run").
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100  # /proc counters' tick, 1/s


@dataclass(frozen=True)
class HostCpu:
    """One reading of the machine's CPU counters: busy and stolen CPU seconds summed over every CPU
    (NaN without /proc/stat), the number of CPUs, and the monotonic time of the reading (s)."""

    busy_s: float
    steal_s: float
    n_cpus: int
    t_s: float

    @classmethod
    def read(cls, path: str = "/proc/stat") -> HostCpu:
        """The aggregate `cpu` line: busy = user + nice + system + irq + softirq (idle, iowait, steal
        and the guest columns, which user already counts, are not busy)."""
        n_cpus = os.cpu_count() or 1
        try:
            with open(path) as f:
                head = f.readline().split()
        except OSError:
            return cls(float("nan"), float("nan"), n_cpus, time.monotonic())
        ticks = [int(x) for x in head[1:9]] + [0] * (9 - len(head))
        user, nice, system, _idle, _iowait, irq, softirq, steal = ticks[:8]
        busy = (user + nice + system + irq + softirq) / CLK_TCK
        return cls(busy, steal / CLK_TCK, n_cpus, time.monotonic())


def host_shares(before: HostCpu, after: HostCpu, ours_cpu_s: float) -> dict[str, float]:
    """Shares of the machine's CPU capacity (all CPUs × wall time) between two readings:
    `others_pct`, busy CPU not used by the measured processes (`ours_cpu_s`, their summed CPU seconds
    over the same window; clamped at 0, the counters tick at 10 ms), and `steal_pct`; plus the
    window's `wall_s`. NaN when /proc/stat was not readable."""
    wall = after.t_s - before.t_s
    capacity = wall * after.n_cpus
    if capacity <= 0:
        return {"others_pct": float("nan"), "steal_pct": float("nan"), "wall_s": wall}
    others = max((after.busy_s - before.busy_s) - ours_cpu_s, 0.0)
    return {
        "others_pct": 100.0 * others / capacity,
        "steal_pct": 100.0 * (after.steal_s - before.steal_s) / capacity,
        "wall_s": wall,
    }
