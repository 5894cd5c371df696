"""CoMA-like 4D sequences from any rig: subjects x labels, neutral -> apex -> neutral, and transitions.

For each (subject, label) take: apex weights (subject style) x per-shape timing envelopes (T, S) plus a
small smooth multiplicative jitter -> ``rig.expression_deltas`` (T, N, 3) on the generic neutral ->
deformation transfer onto the subject's neutral -> + neutral + ~0.05 mm vertex noise, float32 mm.
Everything is vectorised over frames. A *transition* goes from the apex of label A straight to the apex of
label B (weights eased between the two apex vectors, ~30 frames), ``kind="transition"``,
``label=A, end_label=B``; its first frame is A's apex pose and its last B's.

``frame_step=k`` keeps every k-th frame, on a grid through the apex so ``Take.apex`` stays exact.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d
from threadpoolctl import threadpool_limits
from tqdm.auto import tqdm

from ..dataset import FaceData, Take
from ..recipes import Recipe, recipes_for
from ..rig import Rig
from .subjects import Subject, apex_weights, label_key, make_subjects
from .timing import MAX_LAG, ease, envelope, sample_timing, transition_length
from .transfer import DeformationTransfer

NOISE_MM = 0.05
JITTER = 0.06  # relative, smooth over ~4 frames


class Synthesiser:
    """Generates takes on one rig; caches each subject's neutral and transfer matrices."""

    def __init__(self, rig: Rig, seed: int = 0, n_modes: int = 20, transfer: bool = True,
                 noise_mm: float = NOISE_MM, jitter: float = JITTER):
        self.rig, self.seed, self.n_modes = rig, seed, n_modes
        self.transfer, self.noise_mm, self.jitter = transfer, noise_mm, jitter
        self._dt = DeformationTransfer(rig.neutral, rig.faces) if transfer else None
        self._cache: dict[int, tuple[np.ndarray, np.ndarray | None]] = {}

    def subjects(self, n: int | list[int]) -> list[Subject]:
        return make_subjects(self.rig, n, self.seed, self.n_modes)

    def neutral(self, subject: Subject) -> np.ndarray:
        return self._prepare(subject)[0]

    def _prepare(self, subject: Subject) -> tuple[np.ndarray, np.ndarray | None]:
        if subject.index not in self._cache:
            neutral = self.rig.subject_neutral(subject.coeffs)
            mats = self._dt.matrices(neutral) if self._dt is not None else None
            self._cache[subject.index] = (neutral, mats)
        return self._cache[subject.index]

    def pose(self, subject: Subject, weights: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        """Vertices (T, N, 3) float32 mm of the subject for weights (T, S) (noise from ``rng``)."""
        neutral, mats = self._prepare(subject)
        deltas = self.rig.expression_deltas(weights)
        if mats is not None:
            deltas = DeformationTransfer.apply(mats, deltas)
        verts = (neutral[None] + deltas).astype(np.float32)
        if rng is not None and self.noise_mm > 0:
            verts += np.float32(self.noise_mm) * rng.standard_normal(size=verts.shape, dtype=np.float32)
        return verts

    def _jitter(self, rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
        if self.jitter <= 0 or shape[0] < 2:
            return np.ones(shape)
        noise = gaussian_filter1d(rng.normal(size=shape), sigma=4.0, axis=0, mode="nearest")
        return 1.0 + self.jitter * noise / max(noise.std(), 1e-9)

    def take(self, subject: Subject, label: str, recipe: Recipe, frame_step: int = 1, repeat: int = 0) -> Take:
        """One neutral -> apex -> neutral take of ``label`` (60-140 frames before ``frame_step``)."""
        weights, apex, rng = self.take_weights(subject, label, recipe, frame_step, repeat)
        verts = self.pose(subject, weights, rng)
        return Take(subject.name, label, verts, apex=apex)

    def take_weights(self, subject: Subject, label: str, recipe: Recipe, frame_step: int = 1,
                     repeat: int = 0) -> tuple[np.ndarray, int, np.random.Generator]:
        """The rig weights (T, S) of :meth:`take`, its apex frame, and the generator its noise comes from."""
        rng = subject.rng(label_key(label), 1, repeat)
        apex_w = apex_weights(self.rig, subject, label, recipe)
        timing = sample_timing(rng, subject.speed)
        t_full, apex = timing.num_frames, timing.apex
        t = np.arange(apex % frame_step, t_full, frame_step, dtype=np.float64)
        lags = rng.uniform(-MAX_LAG, MAX_LAG, size=len(apex_w))
        env = envelope(t[:, None] - lags[None], timing, subject.ease)  # (T, S)
        weights = apex_w[None] * env * self._jitter(rng, env.shape)
        weights[t == apex] = apex_w  # the apex frame is the recipe's apex pose
        return weights, (apex - apex % frame_step) // frame_step, rng

    def transition(self, subject: Subject, a: str, b: str, recipes: dict[str, Recipe]) -> Take:
        """Apex of ``a`` -> apex of ``b`` (~30 frames, eased, both ends exact apex poses)."""
        rng = subject.rng(label_key(a), label_key(b), 2)
        wa = apex_weights(self.rig, subject, a, recipes[a])
        wb = apex_weights(self.rig, subject, b, recipes[b])
        n = transition_length(rng, subject.speed)
        x = np.linspace(0.0, 1.0, n)
        s = ease(x, subject.ease)[:, None]
        bump = np.sin(np.pi * x)[:, None]  # jitter vanishes at both ends
        weights = (wa + (wb - wa) * s) * (1.0 + bump * (self._jitter(rng, (n, len(wa))) - 1.0))
        return Take(subject.name, a, self.pose(subject, np.clip(weights, 0, 1), rng),
                    apex=None, kind="transition", end_label=b)


def _facedata(synth: Synthesiser, subjects: list[Subject], takes: list[Take], source: str) -> FaceData:
    neutrals = {s.name: synth.neutral(s).astype(np.float32) for s in subjects}
    return FaceData(np.asarray(synth.rig.faces, np.int64), np.asarray(synth.rig.landmarks, np.int64),
                    neutrals, takes, "mm", source)


def synthesise(rig: Rig, subjects: int | list[int], labels: list[str], recipes: dict[str, Recipe] | None = None,
               seed: int = 0, frame_step: int = 1, transfer: bool = True, progress: bool = True,
               source: str = "", **kwargs) -> FaceData:
    """Expression takes of every subject x label as :class:`FaceData` (float32 mm)."""
    recipes = recipes or recipes_for(labels)
    synth = Synthesiser(rig, seed=seed, transfer=transfer, **kwargs)
    subs = synth.subjects(subjects)
    takes = []
    # small matrix products: one BLAS thread is much faster than several fighting over shared cores
    with threadpool_limits(1, user_api="blas"), \
            tqdm(total=len(subs) * len(labels), desc=f"synth {rig.name}", disable=not progress) as bar:
        for sub in subs:
            for label in labels:
                takes.append(synth.take(sub, label, recipes[label], frame_step))
                bar.update()
    return _facedata(synth, subs, takes, source or f"synth:{rig.name}")


def build_transitions(rig: Rig, pairs: list[tuple[str, str]], subjects: int | list[int] = 12, seed: int = 0,
                      recipes: dict[str, Recipe] | None = None, progress: bool = True, **kwargs) -> FaceData:
    """Ground-truth transitions (apex A -> apex B) of each subject for each pair; same subjects per seed."""
    recipes = recipes or recipes_for(sorted({lab for p in pairs for lab in p}))
    synth = Synthesiser(rig, seed=seed, **kwargs)
    subs = synth.subjects(subjects)
    takes = []
    with threadpool_limits(1, user_api="blas"), \
            tqdm(total=len(subs) * len(pairs), desc=f"transitions {rig.name}", disable=not progress) as bar:
        for sub in subs:
            for a, b in pairs:
                takes.append(synth.transition(sub, a, b, recipes))
                bar.update()
    return _facedata(synth, subs, takes, f"synth:transitions:{rig.name}")
