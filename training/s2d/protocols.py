"""The paper's evaluation protocols as named train / test :class:`FaceData` pairs.

Thin wrappers over :mod:`training.data.splits` (deterministic, natural-sorted contiguous folds;
``neutral`` always trains): ``expression_folds`` (k-fold over labels: every subject in train and test,
unseen expressions tested), ``identity_folds`` (k-fold over subjects: unseen faces tested),
``expression_holdout`` / ``identity_holdout`` (one split holding out ``n`` labels / subjects, drawn with
``seed``). Only takes of kind "expression" are used, so no transition leaks a held-out label.
"""

from __future__ import annotations

from dataclasses import dataclass

from training.data import splits
from training.data.dataset import FaceData

KIND = "expression"


@dataclass
class Split:
    name: str
    train: FaceData
    test: FaceData


def _make(data: FaceData, split: splits.Split, name: str) -> Split:
    train, test = splits.apply_split(data, split, kind=KIND)
    return Split(name, train, test)


def expression_folds(data: FaceData, k: int = 4, seed: int | None = None) -> list[Split]:
    folds = splits.expression_folds(data.labels, k, shuffle_seed=seed)
    return [_make(data, s, f"expression fold {i + 1}/{k} (test: {', '.join(s.test)})") for i, s in enumerate(folds)]


def identity_folds(data: FaceData, k: int = 4, seed: int | None = None) -> list[Split]:
    folds = splits.identity_folds(data.subjects, k, shuffle_seed=seed)
    return [_make(data, s, f"identity fold {i + 1}/{k} (test: {', '.join(s.test)})") for i, s in enumerate(folds)]


def expression_holdout(data: FaceData, n: int = 2, seed: int = 0) -> Split:
    s = splits.holdout(data.labels, n, seed=seed, by="label")
    return _make(data, s, f"{n}-expression hold-out (test: {', '.join(s.test)})")


def identity_holdout(data: FaceData, n: int = 10, seed: int = 0) -> Split:
    n = min(n, len(data.subjects) - 1)
    s = splits.holdout(data.subjects, n, seed=seed, by="subject")
    return _make(data, s, f"{n}-identity hold-out (test: {', '.join(s.test)})")
