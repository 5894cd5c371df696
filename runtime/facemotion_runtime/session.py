"""A thin onnxruntime session layer: one lazily created session per model file.

:class:`OnnxModel` builds its ``onnxruntime.InferenceSession`` on first use (under a lock, so two threads
never build it twice) with explicit execution ``providers`` (default ``["CPUExecutionProvider"]``) and
``intra_op_num_threads`` (default :func:`facemotion_runtime.threads.default_threads`).
``InferenceSession.run`` is thread-safe, so one session serves every thread.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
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
                 expected_metadata: dict[str, str] | None = None):
        self.path = Path(path)
        self.expected_metadata = expected_metadata
        self.providers = list(providers or DEFAULT_PROVIDERS)
        self.threads = int(threads) if threads else default_threads()
        if self.threads < 1:
            raise ModelError(f"threads must be >= 1, got {threads}")
        self._session = None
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
