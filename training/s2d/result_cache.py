"""On-disk cache of the S2D evaluation's per-(split, method) results.

A result (an :class:`~training.s2d.metrics.ErrorStats`, fit details, seconds) is keyed by a digest of
the split's train and test data (every vertex of every take, the subjects and labels), the method's
name and its settings, and :data:`VERSION` (bumped when a method's code changes what it computes).
So a rerun with more folds, or of the report, only fits what it has not measured yet. Files live
under ``$FACEMOTION_CACHE/s2d_eval/results/``; a broken file is ignored and recomputed.
"""

from __future__ import annotations

import hashlib
import json
import pickle
from pathlib import Path

from facemotion_runtime._atomic import atomic_path

from training.cache import cache_root
from training.data.dataset import FaceData

VERSION = 2


def _root() -> Path:
    return cache_root("s2d_eval", "results")


def _update(h, data: FaceData) -> None:
    h.update(json.dumps([data.source, list(data.subjects), list(data.labels), int(data.num_vertices)]).encode())
    for t in data.takes:
        h.update(f"{t.subject}|{t.label}|{t.kind}|{t.vertices.shape}".encode())
        h.update(t.vertices.tobytes())
    for k in data.subjects:
        h.update(data.neutrals[k].tobytes())


def split_digest(train: FaceData, test: FaceData, also: dict | None = None) -> str:
    """A digest of everything a method sees (train) and is scored on (test, and the extra FrameSets
    ``also``)."""
    h = hashlib.sha256()
    _update(h, train)
    h.update(b"|test|")
    _update(h, test)
    for name, fs in sorted((also or {}).items()):
        h.update(f"|also|{name}|".encode())
        h.update(fs.landmark.tobytes())
        h.update(fs.dense.tobytes())
    return h.hexdigest()


def key(data_digest: str, method: str, config: dict) -> str:
    text = json.dumps({"v": VERSION, "data": data_digest, "method": method, "config": config},
                      sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def load(k: str) -> dict | None:
    path = _root() / f"{k}.pkl"
    if not path.is_file():
        return None
    try:
        with open(path, "rb") as f:
            return pickle.load(f)
    except (OSError, EOFError, pickle.UnpicklingError, AttributeError):
        return None


def save(k: str, result: dict) -> None:
    with atomic_path(_root() / f"{k}.pkl") as tmp, open(tmp, "wb") as f:
        pickle.dump(result, f)
