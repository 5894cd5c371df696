"""A thin onnxruntime session layer: one lazily created, contract-checked session per model file.

:class:`OnnxModel` builds its ``onnxruntime.InferenceSession`` on first use (under a lock, so two threads
never build it twice) with explicit execution ``providers`` (default ``["CPUExecutionProvider"]``) and
``intra_op_num_threads`` = ``threads`` (1 for the bundle's sessions, see below; at most :data:`MAX_THREADS`). ``InferenceSession.run`` is thread-safe, so one session serves every thread.

Opening a session (each step a :class:`~facemotion_runtime.errors.ModelError` naming the file):

1. the file is read once into memory and, given its manifest entry, its size and sha256 are checked
   (:func:`~facemotion_runtime.manifest.read_verified`) -- onnxruntime parses those bytes, never the path;
2. a model whose tensors use ONNX *external data* is refused (:mod:`~facemotion_runtime.onnx_scan`):
   such data would be outside the sha256 check, and a model loaded from bytes never resolves a path;
3. the model's ``metadata_props`` must equal the manifest's copy, and its inputs and outputs (names,
   element types, ranks and fixed dimensions) the contract's (:mod:`~facemotion_runtime.contracts`).

:meth:`OnnxModel.run` turns onnxruntime's run-time errors into :class:`ModelError` and checks the
outputs' shapes (against the batch of the first input) and that they are finite.

Threads (docs/performance.md): the runtime's kernels are short (a decoder run of a few frames is ~100
kernels of tens of microseconds), so onnxruntime's intra-op pool mostly synchronises and, after each run,
spins its workers for milliseconds, stealing the cores the next stage needs. :meth:`OnnxModel.run_chunks`
scales instead over *concurrent runs*: frame chunks run at the same time on ``workers`` threads, each on a
single-threaded session (the GIL is released inside ``run``), so no worker ever waits or spins and every
chunk is computed by the same kernels whatever the number of workers (bit-identical output). The helper
threads are kept off the caller's CPU (:mod:`~facemotion_runtime.helper_threads`): after an idle pause a
virtual machine would otherwise run both on one core.
"""

from __future__ import annotations

import contextlib
import itertools
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from pathlib import Path
from typing import TypeVar

import numpy as np

from .errors import InputError, ModelError
from .helper_threads import HelperPool
from .manifest import read_verified
from .onnx_scan import external_tensors
from .threads import default_threads

DEFAULT_PROVIDERS = ("CPUExecutionProvider",)
MAX_THREADS = 1024
FIX = "reinstall facemotion-runtime or rebuild the models"
T = TypeVar("T")


def check_threads(threads: int | None) -> int:
    """``threads`` (``None``: the default) as an int in [1, :data:`MAX_THREADS`], else :class:`InputError`."""
    if threads is None:
        return default_threads()
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or not 1 <= threads <= MAX_THREADS:
        raise InputError(f"threads must be an integer from 1 to {MAX_THREADS}, got {threads!r}")
    return int(threads)


def session_options(threads: int | None = None):
    """Session options with ``threads`` intra-op threads, one inter-op thread and full graph optimisation."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = check_threads(threads or None)
    opts.inter_op_num_threads = 1
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.log_severity_level = 3
    return opts


def _first_line(exc: BaseException, limit: int = 300) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= limit else text[:limit] + "..."


def _check_io(name: str, kind: str, found, specs) -> None:
    """Compare a session's ``get_inputs()``/``get_outputs()`` with the contract's specs."""
    got = [(a.name, a.type, tuple(a.shape)) for a in found]
    if [g[0] for g in got] != [s[0] for s in specs]:
        raise ModelError(f"{name} has {kind} {[g[0] for g in got]}, the contract says {[s[0] for s in specs]}; {FIX}")
    for (arg, typ, shape), (_, want_type, want_shape) in zip(got, specs):
        fixed_ok = all(w is None or not isinstance(d, int) or d == w for d, w in zip(shape, want_shape))
        if typ != want_type or len(shape) != len(want_shape) or not fixed_ok:
            raise ModelError(f"{name}: {kind[:-1]} '{arg}' is {typ} {list(shape)}, the contract (its metadata) "
                             f"says {want_type} {['batch' if w is None else w for w in want_shape]}; {FIX}")


#: rows of a decoder run are padded up to a multiple of this when the run size is one: a fused S2D-Dec graph
#: decodes 30 frames as one run of 32 in 18.2 ms and as one of 30 in 18.6 (5,094 vertices; 43.2 and 43.7 on
#: 11,248; 1 thread, ``benchmarks.decoder_graphs``; likely: its kernels then have no partial 8-float SIMD tails)
RUN_ALIGN = 8


def balanced_runs(count: int, chunk: int, workers: int) -> list[tuple[int, int, int]]:
    """``(start, stop, size)`` of the runs that cover ``count`` rows: at most ``chunk`` rows each, and as many
    runs as ``workers`` can take at once while each has :data:`RUN_ALIGN` rows or more, of equal sizes.

    Where ``chunk`` is a multiple of :data:`RUN_ALIGN`, every run's ``size`` is its rows padded up to a
    multiple of it (not a call of fewer than ``RUN_ALIGN // 2`` rows), so no run is a 1-row product, whose
    kernels round differently: a row's result does not depend on ``workers`` (tests/test_runtime_load_and_chunks.py).
    """
    if count <= 0:
        return []
    chunk = max(1, int(chunk))
    runs = max(-(-count // chunk), min(max(1, int(workers)), -(-count // RUN_ALIGN)))
    step = -(-count // runs)
    aligned = chunk % RUN_ALIGN == 0 and count >= RUN_ALIGN // 2
    if aligned:
        step = min(chunk, -(-step // RUN_ALIGN) * RUN_ALIGN)
    out = []
    for start in range(0, count, step):
        stop = min(count, start + step)
        out.append((start, stop, -(-(stop - start) // RUN_ALIGN) * RUN_ALIGN if aligned else stop - start))
    return out


def run_inputs(x: np.ndarray, chunk: int, workers: int) -> list[tuple[int, int, np.ndarray]]:
    """``(start, stop, input)`` per run of :func:`balanced_runs` over the rows of ``x``: the input is
    ``x[start:stop]``, followed by zero rows up to the run's size (an aligned run is faster than a shorter one)."""
    out = []
    for start, stop, size in balanced_runs(len(x), chunk, workers):
        part = x[start:stop]
        if size > len(part):
            part = np.concatenate([part, np.zeros((size - len(part),) + x.shape[1:], x.dtype)])
        out.append((start, stop, part))
    return out


class OnnxModel:
    """An ONNX model file and its (lazy) inference session.

    ``entry`` is the file's manifest entry (sha256 and size, checked on the bytes that are parsed);
    ``expected_metadata`` the manifest's copy of its metadata; ``io`` the contract's
    ``(inputs, outputs)`` (:func:`~facemotion_runtime.contracts.generator_io`). Each is checked if given.
    """

    def __init__(self, path: str | Path, providers: Sequence[str] | None = None, threads: int | None = None,
                 expected_metadata: dict[str, str] | None = None, *, entry: dict | None = None,
                 io: tuple[list, list] | None = None, workers: int = 1):
        self.path = Path(path)
        self.expected_metadata = expected_metadata
        self.entry = entry
        self.io = io
        self.providers = list(providers or DEFAULT_PROVIDERS)
        self.threads = check_threads(threads or None)
        #: concurrent runs of :meth:`run_chunks` (threads of this process, each running one chunk)
        self.workers = check_threads(workers)
        self._session = None
        self._pool: HelperPool | None = None
        self._lock = threading.Lock()

    @property
    def session(self):
        """The ``onnxruntime.InferenceSession``, created (and checked) on first access."""
        if self._session is None:
            with self._lock:
                if self._session is None:
                    self._session = self._create()
        return self._session

    def _read(self) -> bytes:
        if self.entry is not None:
            return read_verified(self.path.parent, self.path.name, self.entry)
        try:
            return self.path.read_bytes()
        except OSError as exc:
            raise ModelError(f"{self.path} cannot be read ({exc.strerror}); {FIX}") from None

    def _create(self):
        import onnxruntime as ort

        available = ort.get_available_providers()
        missing = [p for p in self.providers if p not in available]
        if missing:
            raise ModelError(f"execution provider(s) {', '.join(missing)} are not available in this "
                             f"onnxruntime; choose from {', '.join(available)}")
        name = self.path.name
        data = self._read()
        try:
            external = external_tensors(data)
        except ValueError as exc:
            raise ModelError(f"{name} is not a valid ONNX model ({exc}); {FIX}") from None
        if external:
            raise ModelError(f"{name} keeps tensors ({', '.join(external[:3])}) in external data files, which "
                             "facemotion does not load; re-export it as one file (onnx.save_model without "
                             "save_as_external_data)")
        try:
            session = ort.InferenceSession(data, sess_options=session_options(self.threads),
                                           providers=self.providers)
        except Exception as exc:  # onnxruntime raises its own exception types
            raise ModelError(f"{name} could not be loaded by onnxruntime ({_first_line(exc)}); {FIX}") from None
        if self.expected_metadata is not None:
            found = dict(session.get_modelmeta().custom_metadata_map)
            if found != self.expected_metadata:
                raise ModelError(f"{name}: its metadata does not match manifest.json; "
                                 "rebuild the manifest (export.manifest) or reinstall the models")
        if self.io is not None:
            _check_io(name, "inputs", session.get_inputs(), self.io[0])
            _check_io(name, "outputs", session.get_outputs(), self.io[1])
        return session

    @property
    def metadata(self) -> dict[str, str]:
        """The model's ``metadata_props`` as a dict of strings."""
        return dict(self.session.get_modelmeta().custom_metadata_map)

    def run(self, outputs: Sequence[str] | None, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        """Run the session (thread-safe); onnxruntime errors and malformed outputs raise :class:`ModelError`."""
        session = self.session
        try:
            result = session.run(None if outputs is None else list(outputs), feeds)
        except MemoryError:
            raise
        except Exception as exc:  # InvalidArgument, Fail, RuntimeException, ... from onnxruntime
            raise ModelError(f"{self.path.name} failed when run by onnxruntime ({_first_line(exc)}); {FIX}") from None
        if self.io is not None and outputs is None:
            batch = len(next(iter(feeds.values()))) if feeds else None
            for value, (arg, _, shape) in zip(result, self.io[1]):
                want = tuple(batch if w is None else w for w in shape)
                if value.shape != want:
                    raise ModelError(f"{self.path.name} returned '{arg}' of shape {value.shape}, the contract "
                                     f"says {want}; {FIX}")
                if not np.all(np.isfinite(value)):
                    raise ModelError(f"{self.path.name} returned NaN or inf in '{arg}'; {FIX}")
        return result

    def run_chunks(self, name: str, x: np.ndarray, chunk: int) -> np.ndarray:
        """The first output of running input ``name`` on ``x`` in runs of at most ``chunk`` rows (axis 0),
        concatenated; the runs are :func:`balanced_runs` for :attr:`workers`.

        Up to :attr:`workers` runs are in flight at once (:meth:`run_tasks`). A row comes out the same whatever
        the split: a chunk below :data:`RUN_ALIGN` splits the same way for every worker count, and with a multiple
        of it every run has at least :data:`RUN_ALIGN` rows or is the call's only run.
        """
        runs = run_inputs(x, chunk, self.workers)
        out: list[np.ndarray | None] = [None] * len(runs)

        def task(i: int) -> None:
            start, stop, feed = runs[i]
            out[i] = self.run(None, {name: feed})[0][:stop - start]

        self.run_tasks(task, len(runs))
        return out[0] if len(out) == 1 else np.concatenate(out)

    def run_tasks(self, task: Callable[[int], None], count: int) -> None:
        """``task(i)`` for ``i`` in ``range(count)``, up to :attr:`workers` at once: the caller's thread and
        a pool of the others take the next index until none is left (each index is taken once)."""
        counter = itertools.count()  # next() on it is atomic under the GIL

        def work() -> None:
            while (i := next(counter)) < count:
                task(i)

        helpers = min(self.workers, count) - 1
        if helpers > 0:
            _ = self.session  # created once, before the threads race for it
            with self.placed():
                futures = [self._executor().submit(work) for _ in range(helpers)]
                try:
                    work()
                finally:
                    for f in futures:  # a helper that has not started finds nothing left: it is not waited for
                        if not f.cancel():
                            f.result()
        else:
            work()

    def submit(self, fn: Callable[[], T]) -> Future[T]:
        """Run ``fn`` on this model's pool of ``workers - 1`` threads (inline with one worker), so other work
        -- e.g. a solve beside the runs -- shares the ``workers`` budget; a worker that finds it busy leaves
        the chunks of :meth:`run_chunks` to the others."""
        if self.workers <= 1:
            done: Future[T] = Future()
            try:
                done.set_result(fn())
            except BaseException as exc:  # noqa: BLE001 - re-raised by result()
                done.set_exception(exc)
            return done
        return self._executor().submit(fn)

    def placed(self):
        """Context of one parallel call: the caller's thread stays on its CPU and the helpers off it
        (:meth:`~facemotion_runtime.helper_threads.HelperPool.placed`; nothing with one worker)."""
        return self._executor().placed() if self.workers > 1 else contextlib.nullcontext()

    @staticmethod
    def claim(future: Future[T], fn: Callable[[], T]) -> T:
        """The result of ``future`` (from :meth:`submit` of ``fn``), or ``fn()`` on the caller's thread when no
        worker has started it yet: a worker that starts late (its CPU busy or waking up) never holds the caller
        up, so no thread count is slower than one."""
        return fn() if future.cancel() else future.result()

    def _executor(self) -> HelperPool:
        if self._pool is None:
            with self._lock:
                if self._pool is None:
                    self._pool = HelperPool(self.workers - 1, f"facemotion-{self.path.stem}")
        return self._pool
