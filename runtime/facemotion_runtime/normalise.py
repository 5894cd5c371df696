"""Landmark-configuration normalisation (paper Sec. 3.1).

A configuration is an array of shape ``(..., k, 3)`` (k landmarks, 3D). Normalising removes its
translation and scale: each configuration is centred on its centroid and divided by its Frobenius
norm, so that ``sum(x**2) == 1``. The centre ``(..., 1, 3)`` and scale ``(..., 1, 1)`` are returned so
that :func:`denormalise` undoes it exactly. Units of the centre and scale are those of the input
(facemotion works in millimetres throughout).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

_TINY = 1e-12


class Normalised(NamedTuple):
    """A normalised configuration and what undoes it: ``x = shape * scale + centre``."""

    shape: np.ndarray
    centre: np.ndarray
    scale: np.ndarray


def normalise(config: np.ndarray) -> Normalised:
    """Centre each ``(k, 3)`` configuration and scale it to unit Frobenius norm.

    Works on any leading batch shape. A degenerate configuration (all points equal) keeps scale 1.
    """
    x = np.asarray(config, dtype=np.float64)
    centre = x.mean(axis=-2, keepdims=True)
    centred = x - centre
    scale = np.sqrt(np.sum(centred**2, axis=(-2, -1), keepdims=True))
    scale = np.where(scale > _TINY, scale, 1.0)
    return Normalised(centred / scale, centre, scale)


def denormalise(shape: np.ndarray, centre: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Undo :func:`normalise`: ``shape * scale + centre``."""
    return np.asarray(shape) * scale + centre
