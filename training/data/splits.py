"""Deterministic train/test splits of subjects (identities) or labels (expressions).

CoMA protocol: identity-independent and expression-independent 4-fold cross-validation. Names are
sorted naturally and cut into ``k`` contiguous folds (``shuffle_seed`` permutes them first, still
deterministically), so 12 subjects give 4 folds of 9 train / 3 test; the 12 non-neutral CoMA
expressions likewise, with ``neutral`` always in train. :func:`holdout` gives a fixed hold-out list
(named, or ``n`` names drawn with a seed). Every function returns :class:`Split` objects whose
``train``/``test`` lists feed :meth:`FaceData.select` (``subjects=`` or ``labels=``); see :func:`apply_split`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from facemotion_runtime.errors import LabelError

from .dataset import FaceData
from .readers import natural_key

NEUTRAL = "neutral"


@dataclass(frozen=True)
class Split:
    """Train and test names (subjects or labels), disjoint."""

    train: list[str]
    test: list[str]
    by: str  # "subject" or "label"


def _ordered(names: Sequence[str], shuffle_seed: int | None) -> list[str]:
    names = sorted(dict.fromkeys(names), key=natural_key)
    if shuffle_seed is not None:
        order = np.random.default_rng(shuffle_seed).permutation(len(names))
        names = [names[i] for i in order]
    return names


def _kfold(names: list[str], k: int, fixed_train: list[str], by: str) -> list[Split]:
    if k < 2 or k > len(names):
        raise ValueError(f"k-fold needs 2 <= k <= {len(names)} (the number of names), got k={k}")
    folds = np.array_split(np.arange(len(names)), k)
    out = []
    for fold in folds:
        test = [names[i] for i in fold]
        train = fixed_train + [n for n in names if n not in test]
        out.append(Split(sorted(train, key=natural_key), sorted(test, key=natural_key), by))
    return out


def identity_folds(subjects: Sequence[str], k: int = 4, shuffle_seed: int | None = None) -> list[Split]:
    """Identity-independent k-fold: each subject is tested in exactly one fold."""
    return _kfold(_ordered(subjects, shuffle_seed), k, [], "subject")


def expression_folds(labels: Sequence[str], k: int = 4, shuffle_seed: int | None = None,
                     neutral: str = NEUTRAL) -> list[Split]:
    """Expression-independent k-fold over the non-neutral labels; ``neutral`` is always in train."""
    names = _ordered([lab for lab in labels if lab != neutral], shuffle_seed)
    return _kfold(names, k, [neutral] if neutral in labels else [], "label")


def holdout(names: Sequence[str], test: Sequence[str] | int, seed: int = 0, by: str = "subject",
            neutral: str = NEUTRAL) -> Split:
    """A fixed hold-out: ``test`` names (checked to exist) or ``test`` names drawn with ``seed``.

    With ``by="label"`` the ``neutral`` label is never held out.
    """
    pool = _ordered(names, None)
    candidates = [n for n in pool if not (by == "label" and n == neutral)]
    if isinstance(test, int):
        if not 0 < test < len(candidates):
            raise ValueError(f"cannot hold out {test} of {len(candidates)} names; keep at least one for training")
        pick = np.random.default_rng(seed).choice(len(candidates), size=test, replace=False)
        held = [candidates[i] for i in sorted(pick)]
    else:
        unknown = sorted(set(test) - set(pool))
        if unknown:
            raise LabelError(f"hold-out name(s) {', '.join(unknown)} are not among {', '.join(pool)}")
        if by == "label" and neutral in test:
            raise LabelError(f"'{neutral}' cannot be held out: every motion starts or ends at it")
        held = list(dict.fromkeys(test))
    train = [n for n in pool if n not in held]
    if not train:
        raise ValueError("a hold-out must leave at least one name for training")
    return Split(train, sorted(held, key=natural_key), by)


def apply_split(data: FaceData, split: Split, kind: str | None = "expression") -> tuple[FaceData, FaceData]:
    """The (train, test) :class:`FaceData` of a split (by subject, or by label keeping all subjects)."""
    if split.by == "subject":
        return data.select(subjects=split.train, kind=kind), data.select(subjects=split.test, kind=kind)
    return data.select(labels=split.train, kind=kind), data.select(labels=split.test, kind=kind)
