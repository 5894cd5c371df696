"""Timing helpers: medians of repeated calls, thread limits for numpy BLAS, torch and onnxruntime."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator

import numpy as np


def median_ms(fn: Callable[[], object], repeats: int, warmup: int = 2) -> dict:
    """Run ``fn`` ``warmup`` times untimed, then ``repeats`` times; median / p10 / p90 in milliseconds."""
    for _ in range(warmup):
        fn()
    times = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        fn()
        times[i] = time.perf_counter() - t0
    ms = times * 1e3
    return {"median_ms": float(np.median(ms)), "p10_ms": float(np.percentile(ms, 10)),
            "p90_ms": float(np.percentile(ms, 90)), "repeats": int(repeats)}


@contextlib.contextmanager
def threads(n: int) -> Iterator[None]:
    """Limit numpy's BLAS (threadpoolctl) and torch's intra-op pool to ``n`` threads inside the block."""
    from threadpoolctl import threadpool_limits

    torch_prev = None
    try:
        import torch

        torch_prev = torch.get_num_threads()
        torch.set_num_threads(n)
    except ImportError:
        pass
    try:
        with threadpool_limits(limits=n):
            yield
    finally:
        if torch_prev is not None:
            import torch

            torch.set_num_threads(torch_prev)
