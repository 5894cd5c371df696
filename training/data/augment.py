"""Transition augmentation on the sphere of SRVFs (Motion3DGAN paper, Sec. 4.1).

Real transitions
    Every expression take (``kind == "expression"``, label X != neutral) is cut at its apex into
    neutral->X (frames ``0..apex``) and X->neutral (``apex..T-1``); each part is re-sampled to 30 frames
    (:func:`facemotion_runtime.srvf.resample_track`). The apex is ``take.apex`` if set, else an override
    from ``apexes``, else the frame of largest mean landmark displacement from the subject's neutral
    (:func:`find_apex`). A part shorter than 2 frames (apex at the first/last frame) is dropped.
Augmented transitions
    Per subject, the neutral->apex motions ``(q_A, L_A)`` of two labels A != B (unit SRVF, amplitude) give
    interpolants ``psi(tau) = geodesic(q_A, q_B, tau)`` with amplitude ``(1 - tau) L_A + tau L_B`` at 30
    values ``tau = linspace(0, 1, 30)``. Each is played from the subject's neutral
    (:func:`facemotion_runtime.motion.landmark_track`) and only its last frame is kept: frame i of the
    A->B track is the apex reached by ``psi(tau_i)``. Frame 0 is A's apex, frame 29 B's, exactly (the
    geodesic ends are the motions themselves). B->A is A->B reversed in time, so each unordered pair is
    integrated once. ``cross_subject=True`` also plays every other subject's (q_A, q_B) on the subject's
    neutral (S^2 instead of S per pair: 12 CoMA subjects x 132 pairs -> 19,008 before selection); the
    endpoints are then the source's apex motions landed on this face, which the selection filters.
Selection
    Prototypes: per label, the mean over takes (all subjects) of the apex displacement from the
    normalised neutral. An augmented A->B scores ``d(first - neutral, proto_A) + d(last - neutral, proto_B)``
    (``d`` = mean per-landmark Euclidean distance, normalised units); the best ``keep_fraction`` of
    each (A, B) pair is kept (``per_pair=False``: of all augmented transitions together).

Everything is computed in each subject's normalised neutral frame (see :mod:`training.data.transitions`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from facemotion_runtime.errors import LabelError
from facemotion_runtime.motion import encode_motion, landmark_track
from facemotion_runtime.normalise import normalise
from facemotion_runtime.sphere import geodesic
from facemotion_runtime.srvf import resample_track
from tqdm.auto import tqdm

from .dataset import FaceData
from .transitions import Transitions

FRAMES = 30
NEUTRAL = "neutral"
_PAIR_CHUNK = 16  # unordered pairs integrated together (30 taus x 30 frames x k x 3 doubles each)


def find_apex(track: np.ndarray, neutral: np.ndarray) -> int:
    """Frame of largest mean landmark displacement of ``track`` (T, k, 3) from ``neutral`` (k, 3)."""
    disp = np.linalg.norm(np.asarray(track) - neutral, axis=-1).mean(axis=-1)
    return int(np.argmax(disp))


def cut_at_apex(track: np.ndarray, apex: int, frames: int = FRAMES) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The onset ``track[:apex+1]`` and offset ``track[apex:]``, each re-sampled to ``frames`` (or None)."""
    onset = resample_track(track[: apex + 1], frames) if apex >= 1 else None
    offset = resample_track(track[apex:], frames) if apex <= len(track) - 2 else None
    return onset, offset


def mean_landmark_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Mean over landmarks of the Euclidean distance of configurations ``(..., k, 3)``."""
    return np.linalg.norm(np.asarray(a) - np.asarray(b), axis=-1).mean(axis=-1)


def pair_transitions(unit: np.ndarray, amplitude: np.ndarray, neutral: np.ndarray, pairs: np.ndarray,
                     frames: int = FRAMES) -> np.ndarray:
    """Augmented tracks (P, frames, k, 3) for index pairs (P, 2) into one subject's motions.

    ``unit`` (L, n, k, 3) / ``amplitude`` (L,) are neutral->apex motions in the normalised frame of the
    subject's ``neutral`` (k, 3) (normalised too); vectorised over pairs and taus.
    """
    tau = np.linspace(0.0, 1.0, frames)
    a, b = pairs[:, 0], pairs[:, 1]
    psi = geodesic(unit[a], unit[b], tau)  # (frames, P, n, k, 3)
    amp = (1.0 - tau)[:, None] * amplitude[a] + tau[:, None] * amplitude[b]  # (frames, P)
    ends = landmark_track((psi, amp), neutral, reference=neutral)[..., -1, :, :]  # (frames, P, k, 3)
    return np.moveaxis(ends, 0, 1)


def _check_labels(labels: Sequence[str]) -> list[str]:
    labels = list(labels)
    if not labels or labels[0] != NEUTRAL:
        raise LabelError(f"the label set must start with '{NEUTRAL}', got {labels[:3]}; put it first")
    if len(set(labels)) != len(labels):
        raise LabelError(f"the label set has duplicates: {labels}")
    return labels


def real_transitions(data: FaceData, labels: Sequence[str], apexes: Mapping[tuple[str, str], int] | None = None,
                     frames: int = FRAMES) -> tuple[Transitions, dict[tuple[str, str], np.ndarray]]:
    """Real neutral->X and X->neutral transitions, and each take's normalised apex configuration.

    Returns the transitions (prototypes included) and ``{(subject, label): apex (k, 3)}`` (first take).
    """
    labels = _check_labels(labels)
    index = {lab: i for i, lab in enumerate(labels)}
    lm = np.asarray(data.landmarks)
    frame = {s: normalise(n[lm].astype(np.float64)) for s, n in data.neutrals.items()}
    rows: dict[str, list] = {k: [] for k in ("start", "end", "tracks", "subject")}
    apex_of: dict[tuple[str, str], np.ndarray] = {}
    disp: dict[str, list[np.ndarray]] = {lab: [] for lab in labels}
    for take in data.takes:
        if take.kind != "expression" or take.label == NEUTRAL or take.label not in index:
            continue
        if take.subject not in frame:
            raise LabelError(f"take of subject {take.subject} has no neutral in the dataset; add it to neutrals")
        f = frame[take.subject]
        track = (take.vertices[:, lm].astype(np.float64) - f.centre) / f.scale
        if take.apex is not None:
            apex = int(take.apex)
        elif apexes and (take.subject, take.label) in apexes:
            apex = int(apexes[(take.subject, take.label)])
        else:
            apex = find_apex(track, f.shape)
        if not 0 <= apex < len(track):
            raise LabelError(f"apex {apex} of {take.subject}/{take.label} is outside its {len(track)} frames")
        apex_of.setdefault((take.subject, take.label), track[apex])
        disp[take.label].append(track[apex] - f.shape)
        onset, offset = cut_at_apex(track, apex, frames)
        x = index[take.label]
        for part, (s, e) in ((onset, (0, x)), (offset, (x, 0))):
            if part is not None:
                rows["start"].append(s)
                rows["end"].append(e)
                rows["tracks"].append(part)
                rows["subject"].append(take.subject)
    k = len(lm)
    protos = np.stack([np.mean(disp[lab], axis=0) if disp[lab] else np.zeros((k, 3)) for lab in labels])
    tracks = np.stack(rows["tracks"]) if rows["tracks"] else np.zeros((0, frames, k, 3))
    ref = np.stack([frame[s].shape for s in rows["subject"]]) if rows["subject"] else np.zeros((0, k, 3))
    if len(tracks):
        unit, amp = encode_motion(tracks, reference=ref)
    else:
        unit, amp = np.zeros((0, frames - 1, k, 3)), np.zeros(0)
    m = len(tracks)
    out = Transitions(labels, rows["start"], rows["end"], tracks, unit, amp, rows["subject"], ["real"] * m, protos,
                      {s: f.shape for s, f in frame.items()}, {s: f.centre for s, f in frame.items()},
                      {s: float(f.scale[0, 0]) for s, f in frame.items()})
    return out, apex_of


def _onset_motions(real: Transitions, subj: str) -> list[int]:
    """Rows of ``subj``'s first non-zero neutral->X motion per label X, in label order."""
    first: dict[int, int] = {}
    for i in np.flatnonzero((real.subject == subj) & (real.start == 0) & (real.end > 0)):
        if real.amplitude[i] > 0:
            first.setdefault(int(real.end[i]), int(i))
    return [first[x] for x in sorted(first)]


def augmented_transitions(real: Transitions, frames: int = FRAMES, progress: bool = True,
                          cross_subject: bool = False) -> Transitions:
    """All augmented X->Y (X != Y, both non-neutral) of each subject, from real neutral->X motions.

    By default a subject's transitions interpolate its own motions (first take per label). With
    ``cross_subject`` every subject's pair of motions (q_A, q_B) is also played on every other subject's
    neutral (unit SRVFs live in normalised frames, so they transfer): S^2 x pairs instead of S x pairs,
    and the prototype selection then drops the combinations that land far from typical apexes.
    """
    labels = real.labels
    k = real.tracks.shape[2] if len(real) else real.prototypes.shape[1]
    subjects = sorted(set(real.subject.tolist()))
    pool: list[np.ndarray] = []  # per source subject: unordered index pairs into real
    for src in subjects:
        idx = _onset_motions(real, src)
        pool.append(np.array([(idx[i], idx[j]) for i in range(len(idx)) for j in range(i + 1, len(idx))],
                             dtype=np.int64).reshape(-1, 2))
    unit_all, amp_all = real.unit.astype(np.float64), real.amplitude.astype(np.float64)
    parts: list[Transitions] = []
    for si, subj in enumerate(tqdm(subjects, desc="augmenting subjects", disable=not progress)):
        pairs = np.concatenate(pool if cross_subject else [pool[si]])
        if not len(pairs):
            continue
        neutral = real.neutral[subj].astype(np.float64)
        tracks, start, end = [], [], []
        for c in range(0, len(pairs), _PAIR_CHUNK):
            pc = pairs[c: c + _PAIR_CHUNK]
            t = pair_transitions(unit_all, amp_all, neutral, pc, frames)
            tracks += [t, t[:, ::-1]]
            start += [real.end[pc[:, 0]], real.end[pc[:, 1]]]
            end += [real.end[pc[:, 1]], real.end[pc[:, 0]]]
        tracks = np.concatenate(tracks)
        u, a = encode_motion(tracks, reference=neutral)
        m = len(tracks)
        parts.append(Transitions(labels, np.concatenate(start), np.concatenate(end), tracks, u, a, [subj] * m,
                                 ["augmented"] * m, real.prototypes, real.neutral, real.centre, real.scale))
    if not parts:
        z = np.zeros((0, frames, k, 3))
        return Transitions(labels, [], [], z, z[:, 1:], [], [], [], real.prototypes, real.neutral, real.centre,
                           real.scale)
    return Transitions.concat(parts)


def prototype_scores(trans: Transitions) -> np.ndarray:
    """Distance of each transition's first frame to its start prototype plus last frame to its end one."""
    if not len(trans):
        return np.zeros(0)
    neutral = np.stack([trans.neutral[s] for s in trans.subject]).astype(np.float64)
    first = trans.tracks[:, 0].astype(np.float64) - neutral
    last = trans.tracks[:, -1].astype(np.float64) - neutral
    return (mean_landmark_distance(first, trans.prototypes[trans.start])
            + mean_landmark_distance(last, trans.prototypes[trans.end]))


def select_closest(trans: Transitions, keep_fraction: float, per_pair: bool = True) -> Transitions:
    """Keep the ``keep_fraction`` of transitions closest to the prototypes (rounded up, per pair)."""
    if not 0.0 < keep_fraction <= 1.0:
        raise ValueError(f"keep_fraction must be in (0, 1], got {keep_fraction}")
    score = prototype_scores(trans)
    groups = (trans.start * len(trans.labels) + trans.end) if per_pair else np.zeros(len(trans), np.int64)
    keep = []
    for g in np.unique(groups):
        members = np.flatnonzero(groups == g)
        n = int(np.ceil(keep_fraction * len(members) - 1e-9))
        keep.append(members[np.argsort(score[members], kind="stable")[:n]])
    return trans.take(np.sort(np.concatenate(keep)) if keep else np.zeros(0, np.int64))


def augment(data: FaceData, labels: Sequence[str], keep_fraction: float = 0.5, seed: int = 0,
            per_pair: bool = True, apexes: Mapping[tuple[str, str], int] | None = None,
            frames: int = FRAMES, progress: bool = True, cross_subject: bool = False) -> Transitions:
    """The Motion3DGAN training set: real neutral->X, X->neutral and the selected augmented X->Y.

    ``seed`` orders the output deterministically-randomly (real first, then augmented, each shuffled),
    so a training loader can take any prefix. See the module docstring for the method.
    """
    real, _ = real_transitions(data, labels, apexes, frames)
    aug = select_closest(augmented_transitions(real, frames, progress, cross_subject), keep_fraction, per_pair)
    rng = np.random.default_rng(seed)
    return Transitions.concat([real.take(rng.permutation(len(real))), aug.take(rng.permutation(len(aug)))])


def format_counts(trans: Transitions) -> str:
    """A compact per-pair count table, e.g. for logs."""
    lines = [f"{len(trans)} transitions ({int(np.sum(trans.origin == 'real'))} real, "
             f"{int(np.sum(trans.origin == 'augmented'))} augmented)"]
    lines += [f"  {a:>14s} -> {b:<14s} {n}" for (a, b), n in trans.counts().items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``python -m training.data.augment --data FACEDATA.npz --out TRANSITIONS.npz [--labels a,b,...]``."""
    import argparse
    import sys

    from facemotion_runtime.errors import FaceMotionError

    ap = argparse.ArgumentParser(prog="python -m training.data.augment",
                                 description="Motion3DGAN training transitions from a FaceData .npz")
    ap.add_argument("--data", required=True, help="FaceData .npz (training.data.build, read_coma, read_vocaset)")
    ap.add_argument("--out", required=True, help="output Transitions .npz")
    ap.add_argument("--labels", default=None, help="comma-separated label set, neutral first (default: the data's)")
    ap.add_argument("--keep", type=float, default=0.5, help="fraction of augmented transitions kept per pair")
    ap.add_argument("--cross-subject", action="store_true", help="also play each subject's motions on the others")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    try:
        try:
            data = FaceData.load(args.data)
        except OSError as exc:
            raise FaceMotionError(f"cannot read {args.data} ({exc.strerror or exc}); give a FaceData .npz") from None
        labels = args.labels.split(",") if args.labels else ["neutral"] + [x for x in data.labels if x != "neutral"]
        trans = augment(data, labels, args.keep, args.seed, cross_subject=args.cross_subject)
        print(format_counts(trans))
        print("wrote", trans.save(args.out))
    except FaceMotionError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
