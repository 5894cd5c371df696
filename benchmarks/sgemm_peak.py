"""This machine's float32 matrix-multiply peak: numpy ``A @ B`` (n x n, float32) at a given thread count.

FLOPs of one product: ``2 n^3``. The best of a few runs is the peak (what the BLAS can reach), measured in
the same process and run as the model timings, with threadpoolctl limiting the BLAS threads.
"""

from __future__ import annotations

import time

import numpy as np

from .timing import threads


def sgemm_gflops(num_threads: int, n: int = 2048, repeats: int = 5) -> dict:
    """Peak (best) and median GFLOP/s of an ``n x n`` float32 matmul with ``num_threads`` BLAS threads."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((n, n), dtype=np.float32)
    b = rng.standard_normal((n, n), dtype=np.float32)
    out = np.empty((n, n), dtype=np.float32)
    with threads(num_threads):
        np.matmul(a, b, out=out)  # warm-up
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            np.matmul(a, b, out=out)
            times.append(time.perf_counter() - t0)
    flops = 2.0 * n**3
    return {"n": n, "threads": num_threads, "peak_gflops": flops / min(times) / 1e9,
            "median_gflops": flops / float(np.median(times)) / 1e9}
