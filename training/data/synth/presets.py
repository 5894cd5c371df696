"""Named synthetic data sets: ``coma-like`` (12 subjects x 13 CoMA labels), ``emotions`` (50 x 7) and
``coma-emotions`` (12 x 19: the CoMA labels and the six basic emotions, what the default bundle knows).

Each builds on rig ``"ours"`` (the procedural face, :func:`training.data.procedural.make_rig`) or
``"ict"`` (ICT-FaceKit, :func:`training.data.rig_files.load_ict_rig`), or on any :class:`Rig` given.
:func:`cached_preset` builds once into ``<cache>/synth/`` (``$FACEMOTION_CACHE`` or
``~/.cache/facemotion``), keyed by preset, rig content, seed, frame step and synthesiser version, and
loads the ``.npz`` thereafter. Memory: coma-like on ICT is ~17k frames x 11,248 vertices (~2.3 GB
float32); ``frame_step=k`` keeps every k-th frame (apex kept).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from facemotion_runtime.errors import FaceMotionError

from training.cache import cache_root

from ..dataset import FaceData
from ..recipes import COMA_LABELS, COMA_RECIPES, EMOTION_LABELS, EMOTION_RECIPES, Recipe
from ..rig import Rig
from ..rig_files import load_ict_rig, load_rig_folder
from .generate import build_transitions, synthesise

SYNTH_VERSION = 1


@dataclass(frozen=True)
class Preset:
    """A data set: how many subjects, which labels and recipes."""

    name: str
    subjects: int
    labels: list[str]
    recipes: dict[str, Recipe]


PRESETS: dict[str, Preset] = {
    "coma-like": Preset("coma-like", 12, COMA_LABELS, COMA_RECIPES),
    "emotions": Preset("emotions", 50, EMOTION_LABELS, EMOTION_RECIPES),
    "coma-emotions": Preset("coma-emotions", 12, COMA_LABELS + EMOTION_LABELS[1:],
                            {**COMA_RECIPES, **EMOTION_RECIPES}),
}
RIGS = ("ours", "ict")


def get_rig(rig: str | Rig) -> Rig:
    """A rig by name (``"ours"`` or ``"ict"``), a path to an ARKit-style rig folder, or the rig itself."""
    if isinstance(rig, Rig):
        return rig
    if rig == "ict":
        return load_ict_rig()
    if rig != "ours" and Path(rig).is_dir():  # an ARKit-style rig folder (see rig_files.load_rig_folder)
        return load_rig_folder(rig)
    if rig == "ours":
        try:
            from ..procedural import make_rig
        except ImportError as exc:
            raise FaceMotionError(f"the procedural rig is not available ({exc}); use rig 'ict'") from None
        return make_rig()
    raise FaceMotionError(f"unknown rig {rig!r}; use one of {', '.join(RIGS)} or pass a Rig")


def get_preset(name: str) -> Preset:
    if name not in PRESETS:
        raise FaceMotionError(f"unknown preset {name!r}; use one of {', '.join(PRESETS)}")
    return PRESETS[name]


def build_preset(name: str, rig: str | Rig, seed: int = 0, frame_step: int = 1, progress: bool = True) -> FaceData:
    """Synthesise a preset on a rig (expression takes; ``source = synth:<preset>:<rig>``)."""
    preset, rig = get_preset(name), get_rig(rig)
    if frame_step < 1:
        raise FaceMotionError(f"frame_step must be >= 1, got {frame_step}")
    return synthesise(rig, preset.subjects, preset.labels, preset.recipes, seed=seed, frame_step=frame_step,
                      progress=progress, source=f"synth:{name}:{rig.name}")


def rig_hash(rig: Rig) -> str:
    """A short hash of a rig's content (geometry, shapes, identity modes, class)."""
    h = hashlib.sha256(f"{type(rig).__module__}.{type(rig).__qualname__}|{rig.name}|{rig.shape_names}".encode())
    arrays = [rig.neutral, rig.faces, rig.landmarks, rig.shape_deltas, rig.identity_basis]
    arrays += [v for k, v in sorted(vars(rig).items())  # extras of rig subclasses (e.g. jaw skinning)
               if isinstance(v, np.ndarray) and not k.startswith("_")
               and k not in ("neutral", "faces", "landmarks", "shape_deltas", "identity_basis")]
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:12]


def cached_preset(name: str, rig: str | Rig, seed: int = 0, frame_step: int = 1, progress: bool = True) -> FaceData:
    """:func:`build_preset`, built once into the cache directory and loaded from there thereafter."""
    get_preset(name)
    rig = get_rig(rig)
    path = (cache_root("synth", create=True) /
            f"{name}-{rig.name}-seed{seed}-step{frame_step}-{rig_hash(rig)}-v{SYNTH_VERSION}.npz")
    if path.is_file():
        try:
            return FaceData.load(path)
        except (OSError, KeyError, ValueError):
            pass  # rebuilt below
    data = build_preset(name, rig, seed=seed, frame_step=frame_step, progress=progress)
    data.save(path)
    return data


def all_pairs(labels: list[str]) -> list[tuple[str, str]]:
    """Every ordered pair of distinct labels."""
    return [(a, b) for a in labels for b in labels if a != b]


def preset_transitions(name: str, rig: str | Rig, pairs: list[tuple[str, str]] | None = None, seed: int = 0,
                       progress: bool = True) -> FaceData:
    """Ground-truth transitions for a preset's subjects (all ordered label pairs by default)."""
    preset, rig = get_preset(name), get_rig(rig)
    return build_transitions(rig, pairs or all_pairs(preset.labels), preset.subjects, seed=seed,
                             recipes=preset.recipes, progress=progress)
