"""In-memory 4D face data shared by the synthesiser, the dataset readers, S2D-Dec and Motion3DGAN.

:class:`FaceData` is a set of *takes* (one recorded or synthesised sequence each: a subject performing
one label) over one topology. Vertices are float32 **millimetres**; readers convert (CoMA and VOCASET
are in metres, ICT-FaceKit in centimetres). ``neutrals`` maps each subject to its neutral mesh; the
dense displacement of a frame is ``frame - neutrals[subject]`` and the landmark displacement is the same
at ``landmarks``. It round-trips through one compact ``.npz``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from facemotion_runtime._atomic import atomic_path


@dataclass
class Take:
    """One sequence: ``vertices`` (T, N, 3) float32 mm of ``subject`` performing ``label``."""

    subject: str
    label: str
    vertices: np.ndarray
    apex: int | None = None  # frame of the expression's apex, where known (synthesised data)
    kind: str = "expression"  # "expression" (neutral-apex-neutral) or "transition" (apex A -> apex B)
    end_label: str | None = None  # for transitions: the label reached at the end


@dataclass
class FaceData:
    """Takes over one topology, with each subject's neutral."""

    faces: np.ndarray  # (F, 3) int64
    landmarks: np.ndarray  # (68,) int64 vertex indices
    neutrals: dict[str, np.ndarray]  # subject -> (N, 3) float32 mm
    takes: list[Take] = field(default_factory=list)
    units: str = "mm"
    source: str = ""  # e.g. "synth:coma-like:ours" or "coma:/path"

    @property
    def subjects(self) -> list[str]:
        return sorted(self.neutrals)

    @property
    def labels(self) -> list[str]:
        return sorted({t.label for t in self.takes})

    @property
    def num_vertices(self) -> int:
        return int(next(iter(self.neutrals.values())).shape[0])

    def select(self, subjects: list[str] | None = None, labels: list[str] | None = None,
               kind: str | None = "expression") -> FaceData:
        """The takes of the given subjects / labels / kind (None: all)."""
        keep = [t for t in self.takes
                if (subjects is None or t.subject in subjects) and (labels is None or t.label in labels)
                and (kind is None or t.kind == kind)]
        neutrals = {s: n for s, n in self.neutrals.items() if subjects is None or s in subjects}
        return FaceData(self.faces, self.landmarks, neutrals, keep, self.units, self.source)

    def frames(self) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """All frames stacked: vertices (F, N, 3), their subjects' neutrals (F, N, 3), subject per frame."""
        verts = np.concatenate([t.vertices for t in self.takes])
        subj = [t.subject for t in self.takes for _ in range(len(t.vertices))]
        neutral = np.stack([self.neutrals[s] for s in subj])
        return verts, neutral, subj

    def save(self, path: str | os.PathLike) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, np.ndarray] = {
            "faces": self.faces, "landmarks": self.landmarks, "units": np.asarray(self.units),
            "source": np.asarray(self.source), "subjects": np.asarray(self.subjects),
            "neutrals": np.stack([self.neutrals[s] for s in self.subjects]).astype(np.float32),
            "take_subject": np.asarray([t.subject for t in self.takes]),
            "take_label": np.asarray([t.label for t in self.takes]),
            "take_kind": np.asarray([t.kind for t in self.takes]),
            "take_end": np.asarray([t.end_label or "" for t in self.takes]),
            "take_apex": np.asarray([-1 if t.apex is None else t.apex for t in self.takes], dtype=np.int64),
            "take_length": np.asarray([len(t.vertices) for t in self.takes], dtype=np.int64),
            "vertices": np.concatenate([t.vertices for t in self.takes], dtype=np.float32)
            if self.takes else np.zeros((0, self.num_vertices, 3), np.float32),
        }
        with atomic_path(path) as tmp:  # a unique temporary: concurrent writers of one cache file do not collide
            np.savez(tmp, **arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> FaceData:
        with np.load(path, allow_pickle=False) as z:
            subjects = [str(s) for s in z["subjects"]]
            neutrals = {s: z["neutrals"][i] for i, s in enumerate(subjects)}
            ends = np.cumsum(z["take_length"])
            starts = ends - z["take_length"]
            verts = z["vertices"]
            takes = [Take(str(s), str(lab), verts[a:b], None if ap < 0 else int(ap), str(k), str(e) or None)
                     for s, lab, k, e, ap, a, b in zip(z["take_subject"], z["take_label"], z["take_kind"],
                                                       z["take_end"], z["take_apex"], starts, ends)]
            return cls(z["faces"], z["landmarks"], neutrals, takes, str(z["units"]), str(z["source"]))
