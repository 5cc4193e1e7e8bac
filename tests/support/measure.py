"""Numbers the tests and benchmarks report: latency percentiles, a process's CPU time and memory."""

from __future__ import annotations

import os

import numpy as np


def percentiles(samples_ms: list[float], target_ms: float | None = None) -> dict[str, float]:
    """Count, p50 and p99 of latencies in milliseconds (and p99 over `target_ms`, if given)."""
    a = np.asarray(samples_ms)
    summary = {
        "n": int(a.size),
        "p50_ms": round(float(np.percentile(a, 50)), 2),
        "p99_ms": round(float(np.percentile(a, 99)), 2),
    }
    if target_ms is not None:
        summary["p99_over_target"] = round(summary["p99_ms"] / target_ms, 3)
    return summary


def cpu_seconds(pid: int) -> float:
    """User plus system CPU time of a process, from /proc."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rss_mb(pid: int) -> float:
    """Resident memory of a process in MiB, from /proc."""
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for {pid}")
