"""What an idle pause does to the next call on this machine: a memory pass, a pure-CPU loop, and two threads
working at once (each timed back-to-back and after a sleep: the regimes of
:func:`benchmarks.isolated.back_to_back` and the paused rows). After an idle pause this virtual machine's
kernel wakes a thread on the CPU of the thread that woke it and moves it only milliseconds later: the
pair's parallel speed-up is the number that shows it. ``two_threads_placed`` repeats it with the runtime's
thread placement (:mod:`facemotion_runtime.helper_threads`): the same machine, the threads kept on
separate CPUs.

``python -m benchmarks.idle_effect`` prints the medians (ms); :mod:`benchmarks.run` stores them as
``idle_effect`` in ``docs/results/performance.json``.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np


def _median_ms(fn, pause_s: float, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        if pause_s > 0:
            time.sleep(pause_s)
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times))


def idle_effect(megabytes: float = 7.0, pause_s: float = 0.05, repeats: int = 30) -> dict:
    """Medians (ms) of a pass over ``megabytes`` of float32 (read + a reduction) and of a pure-Python loop
    touching no memory, back-to-back and after ``pause_s`` of sleep, with their after / back-to-back ratios."""
    data = np.ones(int(megabytes * 2**20 / 4), np.float32)

    def memory() -> None:
        float((data * 2.0).sum())

    def cpu() -> None:
        s = 0.0
        for i in range(100_000):
            s += i * 0.5

    out: dict = {"megabytes": megabytes, "pause_s": pause_s, "repeats": repeats}
    for name, fn in (("memory_pass", memory), ("cpu_loop", cpu)):
        warm, idle = _median_ms(fn, 0.0, repeats), _median_ms(fn, pause_s, repeats)
        out[name] = {"back_to_back_ms": warm, "after_idle_ms": idle, "ratio": idle / warm}
    out["two_threads"] = two_threads(pause_s, repeats)
    out["two_threads_placed"] = two_threads(pause_s, repeats, placed=True)
    return out


def two_threads(pause_s: float = 0.05, repeats: int = 30, updates: int = 40, placed: bool = False) -> dict:
    """Parallel speed-up of two threads each hashing ``updates`` x 256 KB (hashlib releases the GIL; the data
    stays in the caches): ``2 x one task / the pair``, back-to-back and after ``pause_s`` of sleep.

    ``placed``: the helper is a :class:`facemotion_runtime.helper_threads.HelperPool` thread and the pair runs
    inside its ``placed()`` (caller kept on its CPU, helper off it), as the runtime's parallel calls do;
    otherwise a plain ``ThreadPoolExecutor`` thread wherever the OS puts it."""
    from facemotion_runtime.helper_threads import HelperPool

    data = b"\0" * (256 * 1024)

    def task() -> None:
        h = hashlib.sha256()
        for _ in range(updates):
            h.update(data)

    pool = HelperPool(1, "idle-effect") if placed else ThreadPoolExecutor(1)
    where = pool.placed if placed else contextlib.nullcontext

    def pair() -> None:
        with where():
            f = pool.submit(task)
            task()
            f.result()

    out: dict = {"task_kib": 256 * updates, "placed": placed}
    try:
        for name, pause in (("back_to_back", 0.0), ("after_idle", pause_s)):
            one, both = _median_ms(task, pause, repeats), _median_ms(pair, pause, repeats)
            out[name] = {"one_ms": one, "pair_ms": both, "parallel_speedup": 2 * one / both}
    finally:
        pool.shutdown()
    return out


if __name__ == "__main__":
    print(json.dumps(idle_effect(), indent=1))
