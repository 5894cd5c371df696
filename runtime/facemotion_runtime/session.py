"""A thin onnxruntime session layer: one lazily created session per model file.

:class:`OnnxModel` builds its ``onnxruntime.InferenceSession`` on first use (under a lock, so two threads
never build it twice) with explicit execution ``providers`` (default ``["CPUExecutionProvider"]``) and
``intra_op_num_threads`` = ``threads`` (default :func:`facemotion_runtime.threads.default_threads`).
``InferenceSession.run`` is thread-safe, so one session serves every thread.

Threads (docs/performance.md): the runtime's kernels are short (a decoder run of a few frames is ~100
kernels of tens of microseconds), so onnxruntime's intra-op pool mostly synchronises and, after each run,
spins its workers for milliseconds, stealing the cores the next stage needs. :meth:`OnnxModel.run_chunks`
scales instead over *concurrent runs*: frame chunks run at the same time on ``workers`` threads, each on a
single-threaded session (the GIL is released inside ``run``), so no worker ever waits or spins and every
chunk is computed by the same kernels whatever the number of workers (bit-identical output).
"""

from __future__ import annotations

import itertools
import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from .errors import ModelError
from .threads import default_threads

DEFAULT_PROVIDERS = ("CPUExecutionProvider",)


def session_options(threads: int | None = None):
    """Session options with ``threads`` intra-op threads, one inter-op thread and full graph optimisation."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = int(threads) if threads else default_threads()
    opts.inter_op_num_threads = 1
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.log_severity_level = 3
    return opts


class OnnxModel:
    """An ONNX model file and its (lazy) inference session."""

    def __init__(self, path: str | Path, providers: Sequence[str] | None = None, threads: int | None = None,
                 expected_metadata: dict[str, str] | None = None, workers: int = 1):
        self.path = Path(path)
        self.expected_metadata = expected_metadata
        self.providers = list(providers or DEFAULT_PROVIDERS)
        self.threads = int(threads) if threads else default_threads()
        #: concurrent runs of :meth:`run_chunks` (threads of this process, each running one chunk)
        self.workers = int(workers)
        if self.threads < 1 or self.workers < 1:
            raise ModelError(f"threads must be >= 1, got {threads if self.threads < 1 else workers}")
        self._session = None
        self._pool: ThreadPoolExecutor | None = None
        self._lock = threading.Lock()

    @property
    def session(self):
        """The ``onnxruntime.InferenceSession``, created on first access."""
        if self._session is None:
            with self._lock:
                if self._session is None:
                    self._session = self._create()
        return self._session

    def _create(self):
        import onnxruntime as ort

        available = ort.get_available_providers()
        missing = [p for p in self.providers if p not in available]
        if missing:
            raise ModelError(f"execution provider(s) {', '.join(missing)} are not available in this "
                             f"onnxruntime; choose from {', '.join(available)}")
        try:
            session = ort.InferenceSession(str(self.path), sess_options=session_options(self.threads),
                                           providers=self.providers)
        except Exception as exc:  # onnxruntime raises its own exception types
            raise ModelError(f"{self.path.name} could not be loaded by onnxruntime ({exc}); "
                             "reinstall facemotion-runtime or rebuild the models") from None
        if self.expected_metadata is not None:
            found = dict(session.get_modelmeta().custom_metadata_map)
            if found != self.expected_metadata:
                raise ModelError(f"{self.path.name}: its metadata does not match manifest.json; "
                                 "rebuild the manifest (export.manifest) or reinstall the models")
        return session

    @property
    def metadata(self) -> dict[str, str]:
        """The model's ``metadata_props`` as a dict of strings."""
        return dict(self.session.get_modelmeta().custom_metadata_map)

    def run(self, outputs: Sequence[str] | None, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        """Run the session; thread-safe."""
        return self.session.run(None if outputs is None else list(outputs), feeds)

    def run_chunks(self, name: str, x: np.ndarray, chunk: int) -> np.ndarray:
        """The first output of running input ``name`` on ``x`` in runs of ``chunk`` rows (axis 0), concatenated.

        Up to :attr:`workers` runs are in flight at once (the caller's thread and a pool of the others);
        each chunk's result does not depend on how many run beside it.
        """
        chunk = max(1, int(chunk))
        starts = range(0, len(x), chunk)
        out: list[np.ndarray | None] = [None] * len(starts)
        counter = itertools.count()  # next() on it is atomic under the GIL: each chunk is taken once

        def work() -> None:
            while (i := next(counter)) < len(starts):
                out[i] = self.run(None, {name: x[starts[i]:starts[i] + chunk]})[0]

        helpers = min(self.workers, len(starts)) - 1
        if helpers > 0:
            _ = self.session  # created once, before the threads race for it
            futures = [self._executor().submit(work) for _ in range(helpers)]
            try:
                work()
            finally:
                for f in futures:
                    f.result()
        else:
            work()
        return np.concatenate(out)

    def _executor(self) -> ThreadPoolExecutor:
        if self._pool is None:
            with self._lock:
                if self._pool is None:
                    self._pool = ThreadPoolExecutor(max_workers=self.workers - 1,
                                                    thread_name_prefix=f"facemotion-{self.path.stem}")
        return self._pool
