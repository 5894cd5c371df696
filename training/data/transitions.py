"""The Motion3DGAN training set: 30-frame landmark transitions between labels, with npz save/load.

Conventions
-----------
* ``labels``: the label set, ``labels[0] == "neutral"``; ``start``/``end`` (M,) int64 index it.
* ``tracks`` (M, 30, k, 3) float32: landmarks in the *subject's normalised neutral frame*,
  ``(x - centre) / scale`` with the centre (1, 3) and Frobenius scale of the subject's neutral
  landmarks (:func:`facemotion_runtime.normalise.normalise`). ``x_mm = track * scale + centre``.
* ``unit`` (M, 29, k, 3) float32 / ``amplitude`` (M,) float32: the motion of each track
  (:func:`facemotion_runtime.motion.encode_motion` with the subject's neutral as reference).
* ``subject`` (M,) str; ``origin`` (M,) str: ``"real"`` (cut from a recorded/synthesised take:
  neutral->X or X->neutral) or ``"augmented"`` (X->Y from the geodesic augmentation).
* ``prototypes`` (L, k, 3) float32: per-label mean apex *displacement* from the normalised neutral
  (row 0, neutral, is zero).
* ``neutral`` maps each subject to its normalised neutral landmarks (k, 3) float64; ``centre`` (1, 3) mm
  and ``scale`` (float, mm) undo the normalisation per subject.
* ``source``: where the transitions came from (free text, e.g. the data set and augmentation seed).
"""

from __future__ import annotations

import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from facemotion_runtime._atomic import atomic_path
from facemotion_runtime.errors import InputError

FORMAT_VERSION = 1


@dataclass
class Transitions:
    """M landmark transitions over a label set (see the module docstring for every field): the augmentation
    writes them, the GAN trains on them (:func:`training.gan.train.prepare` makes its float64 tensors)."""

    labels: list[str]
    start: np.ndarray
    end: np.ndarray
    tracks: np.ndarray
    unit: np.ndarray
    amplitude: np.ndarray
    subject: np.ndarray
    origin: np.ndarray
    prototypes: np.ndarray
    neutral: dict[str, np.ndarray] = field(default_factory=dict)
    centre: dict[str, np.ndarray] = field(default_factory=dict)
    scale: dict[str, float] = field(default_factory=dict)
    source: str = ""

    def __post_init__(self) -> None:
        self.start = np.asarray(self.start, dtype=np.int64)
        self.end = np.asarray(self.end, dtype=np.int64)
        self.tracks = np.asarray(self.tracks, dtype=np.float32)
        self.unit = np.asarray(self.unit, dtype=np.float32)
        self.amplitude = np.asarray(self.amplitude, dtype=np.float32)
        self.subject = np.asarray(self.subject, dtype=str)
        self.origin = np.asarray(self.origin, dtype=str)
        self.prototypes = np.asarray(self.prototypes, dtype=np.float32)
        m = len(self.start)
        if not (len(self.end) == len(self.tracks) == len(self.unit) == len(self.amplitude) == len(self.subject)
                == len(self.origin) == m):
            raise InputError("Transitions fields must all have M rows; build them together")
        if m and (self.tracks.shape[1] - 1 != self.unit.shape[1]):
            raise InputError(f"tracks {self.tracks.shape} and unit SRVFs {self.unit.shape} disagree in frames")
        if self.labels and self.labels[0] != "neutral":
            raise InputError(f"labels must start with 'neutral', got {self.labels[:3]}")

    def __len__(self) -> int:
        return len(self.start)

    @property
    def subjects(self) -> list[str]:
        """The subjects with a known neutral, sorted."""
        return sorted(self.neutral)

    @property
    def neutrals(self) -> np.ndarray:
        """The subjects' normalised neutral landmarks stacked (S, k, 3) float64, in :attr:`subjects` order."""
        return np.stack([np.asarray(self.neutral[s], np.float64) for s in self.subjects])

    @property
    def neutral_scale_mm(self) -> float:
        """Mean Frobenius scale (mm) of the subjects' centred neutral landmarks: normalised units -> mm."""
        return float(np.mean([float(v) for v in self.scale.values()])) if self.scale else 1.0

    def counts(self) -> dict[tuple[str, str], int]:
        """Number of transitions per (start label, end label)."""
        c = Counter(zip(self.start.tolist(), self.end.tolist()))
        return {(self.labels[a], self.labels[b]): n for (a, b), n in sorted(c.items())}

    def take(self, mask_or_index: np.ndarray) -> Transitions:
        """The transitions at a boolean mask or integer index array."""
        i = np.asarray(mask_or_index)
        return Transitions(self.labels, self.start[i], self.end[i], self.tracks[i], self.unit[i],
                           self.amplitude[i], self.subject[i], self.origin[i], self.prototypes,
                           self.neutral, self.centre, self.scale, self.source)

    def tracks_mm(self) -> np.ndarray:
        """``tracks`` mapped back to each subject's face (mm), float64."""
        c = np.stack([self.centre[s] for s in self.subject]).reshape(-1, 1, 1, 3)
        s = np.array([self.scale[s] for s in self.subject]).reshape(-1, 1, 1, 1)
        return self.tracks.astype(np.float64) * s + c

    @staticmethod
    def concat(parts: list[Transitions]) -> Transitions:
        """Join transition sets over the same labels (prototypes and subject frames of the first win)."""
        if not parts:
            raise InputError("nothing to concatenate")
        first = parts[0]
        if any(p.labels != first.labels for p in parts):
            raise InputError("cannot join transitions over different label sets")
        neutral, centre, scale = {}, {}, {}
        for p in reversed(parts):
            neutral.update(p.neutral)
            centre.update(p.centre)
            scale.update(p.scale)
        cat = [np.concatenate([getattr(p, f) for p in parts])
               for f in ("start", "end", "tracks", "unit", "amplitude", "subject", "origin")]
        return Transitions(first.labels, *cat, first.prototypes, neutral, centre, scale, first.source)

    def save(self, path: str | os.PathLike) -> Path:
        """Write one ``.npz`` (no pickles) atomically."""
        subjects = sorted(self.neutral)
        k = self.tracks.shape[2] if len(self) else self.prototypes.shape[1]
        arrays = {
            "format_version": np.int64(FORMAT_VERSION), "labels": np.asarray(self.labels, dtype=str),
            "start": self.start, "end": self.end, "tracks": self.tracks, "unit": self.unit,
            "amplitude": self.amplitude, "subject": self.subject, "origin": self.origin,
            "prototypes": self.prototypes, "subjects": np.asarray(subjects, dtype=str),
            "neutral": np.stack([self.neutral[s] for s in subjects]).astype(np.float64)
            if subjects else np.zeros((0, k, 3)),
            "centre": np.stack([np.asarray(self.centre[s]).reshape(1, 3) for s in subjects]).astype(np.float64)
            if subjects else np.zeros((0, 1, 3)),
            "scale": np.asarray([self.scale[s] for s in subjects], dtype=np.float64),
            "source": np.asarray(self.source),
        }
        path = Path(path)
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, **arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> Transitions:
        """Read a file written by :meth:`save`."""
        path = Path(path)
        if not path.is_file():
            raise InputError(f"transitions file {path} does not exist; build it with training.data.augment")
        try:
            with np.load(path, allow_pickle=False) as z:
                version = int(z["format_version"])
                if version != FORMAT_VERSION:
                    raise InputError(f"{path} has transitions format {version}, this code reads "
                                     f"{FORMAT_VERSION}; rebuild it")
                subjects = [str(s) for s in z["subjects"]]
                return cls([str(x) for x in z["labels"]], z["start"], z["end"], z["tracks"], z["unit"],
                           z["amplitude"], z["subject"], z["origin"], z["prototypes"],
                           {s: z["neutral"][i] for i, s in enumerate(subjects)},
                           {s: z["centre"][i] for i, s in enumerate(subjects)},
                           {s: float(z["scale"][i]) for i, s in enumerate(subjects)},
                           str(z["source"]) if "source" in z.files else "")
        except (KeyError, ValueError, OSError) as exc:
            raise InputError(f"{path} is not a transitions file ({type(exc).__name__}: {exc})") from None
