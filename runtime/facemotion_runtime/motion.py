"""Landmark motions applied to faces: SRVF integration and mesh displacement.

A *motion* is a unit SRVF ``q_hat`` ``(..., n, k, 3)`` plus its amplitude ``L`` (curve length), see
:mod:`facemotion_runtime.srvf`. Motions live in *normalised* landmark space: a track is expressed in
the centre and scale of a reference configuration (by default its first frame; for a subject, its
neutral landmarks), so one motion can be played on any face. :func:`encode_motion` takes a track to a
motion, :func:`landmark_track` plays a motion from a face's start landmarks, and
:func:`displace` adds dense per-vertex displacements to a neutral mesh (``face = neutral + d``).
Units are those of the face (millimetres in facemotion); SRVFs and amplitudes are unit-free.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .normalise import normalise
from .srvf import curve_from_srvf, from_unit, srvf, to_unit


class Motion(NamedTuple):
    """A landmark motion: unit SRVF ``(..., n, k, 3)`` and amplitude ``(...)``."""

    unit: np.ndarray
    amplitude: np.ndarray


def encode_motion(track: np.ndarray, reference: np.ndarray | None = None) -> Motion:
    """Encode a track ``(..., T, k, 3)`` in the normalised frame of ``reference`` ``(..., k, 3)``.

    ``reference`` defaults to the first frame of the track.
    """
    track = np.asarray(track, dtype=np.float64)
    ref = track[..., 0, :, :] if reference is None else np.asarray(reference, dtype=np.float64)
    n = normalise(ref)
    local = (track - n.centre[..., None, :, :]) / n.scale[..., None, :, :]
    return Motion(*to_unit(srvf(local)))


def landmark_track(motion: Motion | tuple[np.ndarray, np.ndarray], start: np.ndarray,
                   reference: np.ndarray | None = None) -> np.ndarray:
    """Play a motion from ``start`` landmarks ``(..., k, 3)``: a track ``(..., n+1, k, 3)`` in face units.

    The normalising centre and scale come from ``reference`` (default: ``start``), e.g. the face's
    neutral landmarks when the motion starts from a non-neutral expression.
    """
    unit, amplitude = motion
    start = np.asarray(start, dtype=np.float64)
    n = normalise(start if reference is None else reference)
    q = from_unit(unit, amplitude)
    local = curve_from_srvf(q, (start - n.centre) / n.scale)
    return local * n.scale[..., None, :, :] + n.centre[..., None, :, :]


def displace(neutral: np.ndarray, displacement: np.ndarray) -> np.ndarray:
    """The face ``neutral + displacement``: ``(N, 3)`` plus ``(..., N, 3)``, float32 out."""
    return (np.asarray(neutral, dtype=np.float32) + np.asarray(displacement, dtype=np.float32)).astype(np.float32, copy=False)
