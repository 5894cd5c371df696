"""Helper threads that never land on the CPU of the thread handing them work.

On a virtual machine (this project's 2-vCPU CI box among them), Linux places a thread woken after an
idle pause on the CPU of the thread that woke it, and moves it away only milliseconds later: for the
whole of a short call the two "parallel" threads share one core, and two threads are slower than one
(``benchmarks/idle_effect.py`` shows it without any model: two hashing threads, 1.87x back-to-back,
1.01x after a 50 ms sleep). The same happens to the caller itself each time it waits for the GIL that a
helper holds: the helper wakes it, onto the helper's CPU.

:class:`HelperPool` keeps its threads' affinity masks off the CPU the submitting thread runs on for the
duration of :meth:`HelperPool.placed` (one parallel call of the runtime; the CPU read with
``sched_getcpu``), and the caller's own thread stays on that CPU meanwhile; its mask is given back on the
way out. The helpers' masks are rewritten only when that CPU changes, so a steady caller pays three cheap
system calls per call.

The masks are only ever narrowed from the process's own (``os.sched_getaffinity`` at creation, so
``taskset`` and container limits are kept) and never to nothing. Where the platform has no
``sched_getcpu`` / ``sched_setaffinity`` (macOS, Windows) or the process may use one CPU only, the pool
is a plain ``ThreadPoolExecutor``. :data:`KEEP_OFF_CALLER` turns the placement off (the benchmarks'
side-by-side baseline).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from typing import TypeVar

T = TypeVar("T")

#: keep helper threads off the submitting thread's CPU (False: plain ThreadPoolExecutor placement)
KEEP_OFF_CALLER = True


def _libc_getcpu() -> Callable[[], int] | None:
    if not hasattr(os, "sched_setaffinity"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        getcpu = libc.sched_getcpu
    except (OSError, AttributeError):
        return None
    getcpu.restype, getcpu.argtypes = ctypes.c_int, []
    return getcpu if getcpu() >= 0 else None


_GETCPU = _libc_getcpu()


def current_cpu() -> int | None:
    """The CPU the calling thread runs on now, or None where the platform does not say."""
    if _GETCPU is None:
        return None
    cpu = _GETCPU()
    return cpu if cpu >= 0 else None


def allowed_cpus() -> frozenset[int]:
    """The CPUs this thread may run on (empty where the platform has no affinity masks)."""
    return _affinity(0) or frozenset()


class HelperPool:
    """``workers`` threads (created on demand), kept off the caller's CPU inside :meth:`placed`."""

    def __init__(self, workers: int, name: str):
        self._allowed = allowed_cpus()
        self._placing = len(self._allowed) > 1 and _GETCPU is not None
        self._lock = threading.Lock()
        self._threads: list[int] = []  # native ids of the pool's threads
        self._avoid: int | None = None  # the CPU the masks now leave out
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix=name, initializer=self._joined)

    def _mask(self, avoid: int | None) -> frozenset[int]:
        rest = self._allowed - {avoid}
        return rest or self._allowed

    def _joined(self) -> None:
        with self._lock:
            self._threads.append(threading.get_native_id())
            avoid = self._avoid
        if self._placing and avoid is not None:
            _set_affinity(0, self._mask(avoid))

    def _keep_off(self, cpu: int | None) -> None:
        if cpu is None or cpu == self._avoid or cpu not in self._allowed:
            return
        with self._lock:
            self._avoid = cpu
            threads = list(self._threads)
        mask = self._mask(cpu)
        for tid in threads:
            _set_affinity(tid, mask)

    @contextmanager
    def placed(self) -> Iterator[None]:
        """For the block's duration: the caller's thread on the CPU it is on, this pool's threads off it.

        One block holds the placement at a time in the process: a block entered while another thread's
        block is open (two calls at once on one ``FaceMotion``) leaves every mask alone, so two callers are
        never held on one CPU; nested blocks of one thread pin once. A no-op where placement is off or
        unavailable."""
        if not (self._placing and KEEP_OFF_CALLER) or getattr(_PINNED, "depth", 0):
            yield
            return
        cpu, before = current_cpu(), _affinity(0)
        if cpu is None or before is None or cpu not in before or not _claim():
            yield
            return
        try:
            self._keep_off(cpu)
            _set_affinity(0, frozenset({cpu}))
            _PINNED.depth = 1
            yield
        finally:
            _PINNED.depth = 0
            _set_affinity(0, before)
            _release()

    def submit(self, fn: Callable[..., T], *args) -> Future[T]:
        """Queue ``fn(*args)`` on a helper thread (off the caller's CPU inside :meth:`placed`)."""
        return self._pool.submit(fn, *args)

    def shutdown(self, wait: bool = True) -> None:
        self._pool.shutdown(wait=wait)


_PINNED = threading.local()  # depth of HelperPool.placed on this thread
_OWNER = threading.Lock()  # held by the one HelperPool.placed block that has placed the threads


def _claim() -> bool:
    """Take the placement if no other thread's block holds it."""
    return _OWNER.acquire(blocking=False)


def _release() -> None:
    _OWNER.release()


def _affinity(tid: int) -> frozenset[int] | None:
    try:
        return frozenset(os.sched_getaffinity(tid))
    except (AttributeError, OSError):
        return None


def _set_affinity(tid: int, cpus: frozenset[int]) -> None:
    try:
        os.sched_setaffinity(tid, cpus)
    except OSError:  # the thread has exited, or a policy forbids it: placement is only a hint
        pass
