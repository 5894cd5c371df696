"""How many CPU threads this process may use: the default ``intra_op_num_threads`` of every session.

The count is the smallest of the CPUs in this process's affinity mask (``os.sched_getaffinity``) and the
container's CPU quota (cgroup v2 ``cpu.max`` or cgroup v1 ``cpu.cfs_quota_us / cpu.cfs_period_us``,
rounded up), never below 1. ``os.cpu_count()`` alone over-counts inside containers and CI runners.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

_CGROUP = Path("/sys/fs/cgroup")


def _read(path: Path) -> str | None:
    try:
        return path.read_text().strip()
    except OSError:
        return None


def _quota(quota: float, period: float) -> int | None:
    if quota <= 0 or period <= 0:
        return None
    return max(1, math.ceil(quota / period))


def cgroup_cpu_limit(root: Path = _CGROUP) -> int | None:
    """CPUs allowed by the cgroup quota (v2 ``cpu.max``, else v1 CFS), or None if unlimited/unknown."""
    v2 = _read(root / "cpu.max")
    if v2:
        parts = v2.split()
        if len(parts) == 2 and parts[0] != "max":
            try:
                return _quota(float(parts[0]), float(parts[1]))
            except ValueError:
                return None
        return None
    for base in (root / "cpu,cpuacct", root / "cpu"):
        q, p = _read(base / "cpu.cfs_quota_us"), _read(base / "cpu.cfs_period_us")
        if q and p:
            try:
                return _quota(float(q), float(p))
            except ValueError:
                return None
    return None


def affinity_cpus() -> int:
    """CPUs in this process's affinity mask (``os.cpu_count()`` where affinity is unavailable)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def default_threads(root: Path = _CGROUP) -> int:
    """The number of threads to use by default: min(affinity, cgroup quota), at least 1."""
    limit = cgroup_cpu_limit(root)
    cpus = affinity_cpus()
    return max(1, min(cpus, limit) if limit else cpus)
