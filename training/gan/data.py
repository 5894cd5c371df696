"""Transition data for Motion3DGAN: loading a Transitions set, and a small synthetic stand-in for tests.

A transition set holds M 30-frame landmark motions between two labels, in the normalised frame of the
subject's neutral landmarks (centre + unit Frobenius norm, :mod:`facemotion_runtime.normalise`):
``tracks`` (M, 30, 68, 3), their unit SRVFs ``unit`` (M, 29, 68, 3) and curve lengths ``amplitude`` (M,),
label indices ``start``/``end`` (M,) into ``labels``, ``subject`` and ``origin`` ('real'/'augmented') per
motion, and ``prototypes`` (L, 68, 3): per-label mean apex displacement from the neutral, normalised units.
``neutral_scale_mm`` is the mean Frobenius norm of the centred neutral landmarks (maps normalised units to
millimetres on a reference face); ``neutrals`` (S, 68, 3) the subjects' normalised neutral landmarks where
known (same order as ``subjects``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np
from facemotion_runtime import errors
from facemotion_runtime.normalise import normalise
from facemotion_runtime.srvf import srvf, to_unit

from training.data.transitions import TransitionFields, Transitions


@dataclass
class TransitionSet(TransitionFields):
    """The fields of :class:`~training.data.transitions.Transitions` as float64 arrays, with the subjects'
    neutrals stacked (S, 68, 3) and one mean ``neutral_scale_mm``."""

    neutral_scale_mm: float = 1.0
    subjects: list[str] = field(default_factory=list)
    neutrals: np.ndarray | None = None
    source: str = ""

    def subset(self, mask: np.ndarray) -> TransitionSet:
        m = np.asarray(mask)
        return TransitionSet(self.labels, self.start[m], self.end[m], self.tracks[m], self.unit[m],
                             self.amplitude[m], self.subject[m], self.origin[m], self.prototypes,
                             self.neutral_scale_mm, self.subjects, self.neutrals, self.source)

    def save(self, path: str | os.PathLike) -> None:
        extra = {} if self.neutrals is None else {"neutrals": self.neutrals}
        np.savez(path, labels=np.asarray(self.labels), start=self.start, end=self.end, tracks=self.tracks,
                 unit=self.unit, amplitude=self.amplitude, subject=self.subject, origin=self.origin,
                 prototypes=self.prototypes, neutral_scale_mm=self.neutral_scale_mm,
                 subjects=np.asarray(self.subjects), source=np.asarray(self.source), **extra)


_KEYS = ("labels", "start", "end", "tracks", "unit", "amplitude", "prototypes")


def _get(obj, key, default=None):
    if isinstance(obj, dict) or hasattr(obj, "files"):
        return obj[key] if key in obj else default
    return getattr(obj, key, default)


def load_transitions(src, source: str = "") -> TransitionSet:
    """A :class:`TransitionSet` from an ``.npz`` path (``Transitions.save`` or :meth:`TransitionSet.save`),
    a ``training.data.transitions.Transitions`` object, a dict of arrays, or a :class:`TransitionSet`."""
    if isinstance(src, TransitionSet):
        return src
    if isinstance(src, (str, os.PathLike)):
        if not os.path.isfile(src):
            raise errors.InputError(f"transition file {src} not found; build it with training.data.augment")
        with np.load(src, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        if "format_version" in arrays:  # the augmentation's Transitions file
            return load_transitions(Transitions.load(src), source=str(src))
        return load_transitions(arrays, source=str(src))
    missing = [k for k in _KEYS if _get(src, k) is None]
    if missing:
        raise errors.InputError(f"transition data lacks {missing}; expected the training.data.transitions fields")
    labels = [str(s) for s in np.asarray(_get(src, "labels")).tolist()]
    m = len(np.asarray(_get(src, "start")))
    neutral = _get(src, "neutral")
    if isinstance(neutral, dict) and neutral:  # Transitions: per-subject dicts
        subjects = sorted(neutral)
        neutrals = np.stack([np.asarray(neutral[s], np.float64) for s in subjects])
        scale = float(np.mean([float(v) for v in _get(src, "scale").values()]))
    else:
        subjects = [str(s) for s in np.asarray(_get(src, "subjects", []))]
        neutrals = _get(src, "neutrals")
        neutrals = None if neutrals is None else np.asarray(neutrals, np.float64)
        sc = _get(src, "neutral_scale_mm")
        scale = float(np.asarray(sc)) if sc is not None else 1.0
    return TransitionSet(
        labels, np.asarray(_get(src, "start"), np.int64), np.asarray(_get(src, "end"), np.int64),
        np.asarray(_get(src, "tracks"), np.float64), np.asarray(_get(src, "unit"), np.float64),
        np.asarray(_get(src, "amplitude"), np.float64),
        np.asarray(_get(src, "subject", np.full(m, "s0"))).astype(str),
        np.asarray(_get(src, "origin", np.full(m, "real"))).astype(str),
        np.asarray(_get(src, "prototypes"), np.float64), scale, subjects, neutrals,
        source or str(np.asarray(_get(src, "source", ""))))


def base_face(seed: int = 0) -> np.ndarray:
    """A fixed face-like 68-landmark configuration (mm): jaw arc, brows, nose, eyes, mouth ring."""
    t = np.linspace(-1.2, 1.2, 17)
    jaw = np.stack([60 * np.sin(t), -70 * np.cos(t) + 10, 20 * np.cos(t)], 1)
    brows = np.stack([np.r_[np.linspace(-45, -10, 5), np.linspace(10, 45, 5)], np.full(10, 40.0), np.full(10, 30.0)], 1)
    nose = np.stack([np.r_[np.zeros(4), np.linspace(-12, 12, 5)], np.r_[np.linspace(30, 0, 4), np.full(5, -5.0)],
                     np.r_[np.linspace(40, 55, 4), np.full(5, 42.0)]], 1)
    a = np.linspace(0, 2 * np.pi, 7)[:-1]
    eyes = np.concatenate([np.stack([c + 12 * np.cos(a), 25 + 5 * np.sin(a), np.full(6, 32.0)], 1) for c in (-30, 30)])
    b = np.linspace(0, 2 * np.pi, 13)[:-1]
    outer = np.stack([25 * np.cos(b), -30 + 10 * np.sin(b), np.full(12, 40.0)], 1)
    c = np.linspace(0, 2 * np.pi, 9)[:-1]
    inner_ring = np.stack([15 * np.cos(c), -30 + 4 * np.sin(c), np.full(8, 38.0)], 1)
    face = np.concatenate([jaw, brows, nose, eyes, outer, inner_ring])
    assert face.shape == (68, 3)
    return face + np.random.default_rng(seed).normal(scale=0.01, size=face.shape)


def synthetic_transitions(num_labels: int = 5, subjects: int = 4, per_pair: int = 3, seed: int = 0,
                          frames: int = 30) -> TransitionSet:
    """Smooth random landmark motions between per-label target configurations (a stand-in for tests).

    Each label has a smooth displacement field of the face (label 0 = neutral = none); each subject has
    its own neutral (a perturbed :func:`base_face`) and intensity per label; each motion eases from the
    start label's apex to the end label's apex with a random timing and a small smooth wobble.
    """
    rng = np.random.default_rng(seed)
    face = base_face()
    labels = ["neutral"] + [f"label{i}" for i in range(1, num_labels)]
    fields = rng.normal(scale=4.0, size=(num_labels, 68, 3)) + rng.normal(scale=6.0, size=(num_labels, 1, 3))
    fields[:, :, :] *= (np.abs(face[None, :, 1:2] + 30) < 45)  # mostly mouth/lower face
    fields[0] = 0.0
    neutrals = face[None] + rng.normal(scale=2.0, size=(subjects, 68, 3))
    tracks, starts, ends, subj = [], [], [], []
    tt = np.linspace(0.0, 1.0, frames)[:, None, None]
    for s in range(subjects):
        inten = rng.uniform(0.7, 1.3, size=num_labels)
        for a in range(num_labels):
            for b in range(num_labels):
                if a == b:
                    continue
                for _ in range(per_pair):
                    k = rng.uniform(0.6, 1.6)
                    w = tt**k
                    w = w * w * (3 - 2 * w)
                    wobble = np.sin(np.pi * tt) * rng.normal(scale=0.8, size=(1, 68, 3))
                    tr = neutrals[s] + (1 - w) * inten[a] * fields[a] + w * inten[b] * fields[b] + wobble
                    tracks.append(tr)
                    starts.append(a)
                    ends.append(b)
                    subj.append(f"s{s}")
    tracks = np.stack(tracks)
    sidx = np.array([int(x[1:]) for x in subj])
    n = normalise(neutrals[sidx])
    local = (tracks - n.centre[:, None]) / n.scale[:, None]
    unit, amp = to_unit(srvf(local))
    ns = normalise(neutrals)
    protos = fields / float(np.mean(ns.scale))
    return TransitionSet(labels, np.array(starts), np.array(ends), local, unit, amp, np.array(subj),
                         np.full(len(starts), "real"), protos, float(np.mean(ns.scale)),
                         [f"s{s}" for s in range(subjects)], ns.shape, "synthetic")
