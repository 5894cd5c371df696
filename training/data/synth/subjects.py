"""Synthetic subjects: identity (N(0, 1) coefficients of the rig's first identity modes) and style.

A subject's style is fixed by its seed: overall intensity (0.6-1.1), speed (0.75-1.35), ease curve,
left/right asymmetry (lopsided smiles), whether it raises one brow only for ``eyebrow``, which way it
does ``mouth_side``, and a per-label jitter of every recipe weight (+-30 %). :func:`apex_weights` turns a
label's recipe into that subject's apex weights (S,) in rig shape order, clipped to [0, 1].
Subject ``i`` of a seed is the same whatever the number of subjects asked for.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from ..recipes import Recipe, expand, mirror
from ..rig import Rig
from .timing import EASES

SMILE_SHAPES = ("mouthSmile", "cheekSquint", "mouthDimple")
BROW_SHAPES = ("browInnerUp", "browOuterUp")


def label_key(label: str) -> int:
    """A stable integer for a label (seeds per-label randomness)."""
    return zlib.crc32(label.encode())


@dataclass(frozen=True)
class Subject:
    """One synthetic subject's identity and style."""

    name: str
    index: int
    seed: int
    coeffs: np.ndarray  # (M,) identity coefficients, zero beyond the first n_modes
    intensity: float
    speed: float
    ease: str
    asymmetry: float  # > 0: left side stronger
    one_brow: str | None  # "_L" / "_R": raises that brow only for "eyebrow"
    side_right: bool  # mouth_side to the right (mirrored recipe)

    def rng(self, *keys: int) -> np.random.Generator:
        """A generator for this subject and the given keys (label, take number, ...)."""
        return np.random.default_rng([self.seed, self.index, *keys])


def make_subject(index: int, seed: int, num_modes: int, n_modes: int = 20, prefix: str = "subj") -> Subject:
    """Subject ``index`` of ``seed`` on a rig with ``num_modes`` identity modes."""
    rng = np.random.default_rng([seed, index, 0x5EED])
    coeffs = np.zeros(num_modes)
    k = min(n_modes, num_modes)
    coeffs[:k] = rng.normal(size=k)
    one_brow = [None, None, None, "_L", "_R"][rng.integers(5)]  # 40 % raise one brow only
    return Subject(name=f"{prefix}{index:03d}", index=index, seed=seed, coeffs=coeffs,
                   intensity=float(rng.uniform(0.6, 1.1)), speed=float(rng.uniform(0.75, 1.35)),
                   ease=EASES[rng.integers(len(EASES))], asymmetry=float(rng.uniform(-0.3, 0.3)),
                   one_brow=one_brow, side_right=bool(rng.integers(2)))


def make_subjects(rig: Rig, n: int | list[int], seed: int = 0, n_modes: int = 20) -> list[Subject]:
    """``n`` subjects (or the given subject indices) for ``rig``."""
    indices = list(range(n)) if isinstance(n, int) else list(n)
    return [make_subject(i, seed, len(rig.identity_basis), n_modes) for i in indices]


def apex_weights(rig: Rig, subject: Subject, label: str, recipe: Recipe) -> np.ndarray:
    """The subject's apex weights (S,) for a label: recipe jittered, scaled, made asymmetric."""
    rng = subject.rng(label_key(label))
    rec = mirror(recipe) if (label == "mouth_side" and subject.side_right) else recipe
    named = expand(rig, rec)
    w = np.zeros(len(rig.shape_names))
    for name, value in named.items():
        base = name[:-2] if name.endswith(("_L", "_R")) else name
        side = name[-2:] if name.endswith(("_L", "_R")) else ""
        a = subject.asymmetry * (1.8 if base in SMILE_SHAPES else 1.0)
        gain = {"_L": 1 + a, "_R": 1 - a}.get(side, 1.0)
        if label == "eyebrow" and subject.one_brow and base in BROW_SHAPES and side and side != subject.one_brow:
            gain *= 0.15
        w[rig.shape_index(name)] = value * gain * rng.uniform(0.7, 1.3)
    return np.clip(w * subject.intensity * rng.uniform(0.92, 1.08), 0.0, 1.0)
