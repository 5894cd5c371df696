"""Data for the Motion3DGAN evaluation: subject-split transition sets and composed ground truth.

``rig_data(rig)`` builds (and caches under ``<cache>/gan/<rig>/``) the CoMA-like set on a rig:
``cached_preset("coma-like", rig)`` -> ``training.data.augment.augment`` -> split by subject (the last
``test_subjects`` subjects in natural order are held out); prototypes are recomputed on the training
subjects only. Composed ground truth: 5 label sequences A->B->C->D (fixed seed), played by the
synthesiser's apex-to-apex transitions (``preset_transitions``, ``kind="transition"``) of the held-out
subjects, each transition re-sampled to 30 frames and chained, in the subject's normalised neutral frame;
and 5 sequences of ``LONG`` (10) transitions the same way (``composed_long``, the drift check of Fig. 7).
``synthetic_data()`` is the same on :func:`training.toy.synthetic_transitions` (for ``--quick``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from facemotion_runtime.normalise import normalise
from facemotion_runtime.srvf import resample_track

from training.data.transitions import Transitions
from training.toy import synthetic_transitions

FRAMES = 30
LONG = 10  # transitions of the long composed sequences


@dataclass
class Composed:
    """One ground-truth composed sequence of a held-out subject (normalised units)."""

    labels: tuple[int, ...]
    subject: str
    neutral: np.ndarray  # (68, 3) the subject's normalised neutral
    track: np.ndarray  # (1 + 29 k, 68, 3)


@dataclass
class EvalData:
    rig: str
    train: Transitions
    test: Transitions
    reference: np.ndarray  # (68, 3) normalised mean training neutral: the face generated motions play on
    composed: list[Composed]
    source: str
    composed_long: list[Composed] = field(default_factory=list)  # LONG transitions each (the no-drift check)


def neutral_of(ts: Transitions, subjects: np.ndarray) -> np.ndarray:
    """Normalised neutral landmarks of each subject name ``(n, 68, 3)``."""
    index = {s: i for i, s in enumerate(ts.subjects)}
    return ts.neutrals[[index[s] for s in subjects]]


def displacements(ts: Transitions) -> np.ndarray:
    """Tracks minus their subject's normalised neutral ``(M, 30, 68, 3)``."""
    return ts.tracks - neutral_of(ts, ts.subject)[:, None]


def train_prototypes(ts: Transitions) -> np.ndarray:
    """Per-label mean apex displacement over the real neutral->X transitions of ``ts`` (row 0 zero)."""
    protos = np.zeros(ts.prototypes.shape)  # float64, as the evaluation composes
    disp = displacements(ts)[:, -1]
    for x in range(1, len(ts.labels)):
        m = (ts.start == 0) & (ts.end == x) & (ts.origin == "real")
        protos[x] = disp[m].mean(axis=0) if m.any() else ts.prototypes[x]
    return protos


def sequences(num_labels: int, count: int = 5, transitions: int = 3, seed: int = 0) -> list[tuple[int, ...]]:
    """``count`` label sequences of ``transitions + 1`` labels, consecutive labels distinct."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        seq = [int(rng.integers(num_labels))]
        for _ in range(transitions):
            seq.append(int(rng.choice([x for x in range(num_labels) if x != seq[-1]])))
        out.append(tuple(seq))
    return out


def split(ts: Transitions, test_subjects: list[str]) -> tuple[Transitions, Transitions]:
    """Train / test by subject, training prototypes on both."""
    held = np.isin(ts.subject, test_subjects)
    train, test = ts.take(~held), ts.take(held)
    protos = train_prototypes(train)
    train.prototypes = test.prototypes = protos
    return train, test


def reference_face(train: Transitions) -> np.ndarray:
    used = sorted(set(train.subject.tolist()))
    return normalise(neutral_of(train, np.asarray(used)).mean(axis=0)).shape


def _chain(parts: list[np.ndarray]) -> np.ndarray:
    return np.concatenate([parts[0]] + [p[1:] for p in parts[1:]])


def synthetic_data(num_labels: int = 5, subjects: int = 5, per_pair: int = 2, seed: int = 0) -> EvalData:
    """The evaluation on a synthetic transition set; the last subject is held out."""
    ts = synthetic_transitions(num_labels, subjects, per_pair, seed)
    test_subj = ts.subjects[-1]
    train, test = split(ts, [test_subj])
    neutral = neutral_of(test, np.asarray([test_subj]))[0]

    def chained(seq):
        parts = [test.tracks[np.flatnonzero((test.start == a) & (test.end == b))[0]] for a, b in zip(seq[:-1], seq[1:])]
        return Composed(seq, test_subj, neutral, _chain(parts))

    composed = [chained(s) for s in sequences(num_labels, seed=seed)]
    composed_long = [chained(s) for s in sequences(num_labels, transitions=LONG, seed=seed)]
    return EvalData("synthetic", train, test, reference_face(train), composed, "synthetic_transitions()", composed_long)


def rig_data(rig: str, cache: Path, test_subjects: int = 3, seed: int = 0, progress: bool = True) -> EvalData:
    """The CoMA-like evaluation data on ``rig`` (built once into ``cache``)."""
    from training.data.augment import augment
    from training.data.readers import natural_key
    from training.data.synth.presets import cached_preset, get_preset

    labels = get_preset("coma-like").labels
    cache.mkdir(parents=True, exist_ok=True)
    tpath, cpath = cache / "transitions.npz", cache / "composed.npz"
    source = f"augment(cached_preset('coma-like', '{rig}'), seed={seed})"
    if not tpath.is_file():
        fd = cached_preset("coma-like", rig, progress=progress)
        apexes = {(t.subject, t.label): t.apex for t in fd.takes if t.apex is not None}
        augment(fd, labels, seed=seed, apexes=apexes, progress=progress).save(tpath)
    ts = Transitions.load(tpath)
    ts.source = source
    held = sorted(ts.subjects, key=natural_key)[-test_subjects:]
    train, test = split(ts, held)
    composed = _composed(rig, held, sequences(len(labels), seed=seed), cpath, ts, labels, seed, progress)
    composed_long = _composed(rig, held, sequences(len(labels), transitions=LONG, seed=seed),
                              cache / f"composed{LONG}.npz", ts, labels, seed, progress)
    return EvalData(rig, train, test, reference_face(train), composed, source, composed_long)


def _composed(rig: str, held: list[str], seqs: list[tuple[int, ...]], path: Path, ts: Transitions, labels: list[str],
              seed: int, progress: bool) -> list[Composed]:
    """Ground-truth composed sequences ``seqs`` of each held-out subject (apex-to-apex takes cached in ``path``)."""
    from training.data.synth.presets import preset_transitions

    if not path.is_file():
        pairs = sorted({(labels[a], labels[b]) for s in seqs for a, b in zip(s[:-1], s[1:])})
        gt = preset_transitions("coma-like", rig, pairs, seed=seed, progress=progress).select(subjects=held, kind=None)
        lm = np.asarray(gt.landmarks)
        rows = {}
        for t in gt.takes:
            f = normalise(gt.neutrals[t.subject][lm].astype(np.float64))
            rows[f"{t.subject}|{t.label}|{t.end_label}"] = resample_track(
                (t.vertices[:, lm].astype(np.float64) - f.centre) / f.scale, FRAMES)
        np.savez(path, **rows)
    with np.load(path) as z:
        rows = {k: z[k] for k in z.files}
    out = []
    for seq in seqs:
        for subj in held:
            parts = [rows[f"{subj}|{labels[a]}|{labels[b]}"] for a, b in zip(seq[:-1], seq[1:])]
            out.append(Composed(seq, subj, neutral_of(ts, np.asarray([subj]))[0], _chain(parts)))
    return out
