"""SRVF encode/decode, amplitude and re-sampling (runtime/facemotion_runtime/srvf.py)."""

from __future__ import annotations

import numpy as np
import pytest
from facemotion_runtime import srvf
from facemotion_runtime.motion import encode_motion, landmark_track
from facemotion_runtime.normalise import denormalise, normalise


def _smooth_track(rng, T, k=68):
    t = np.linspace(0, 1, T)[:, None, None]
    base = rng.normal(size=(k, 3)) * 40
    amp = rng.normal(size=(k, 3)) * 3
    return base + amp * np.sin(np.pi * t) ** 2 + 0.5 * amp * t


def _noisy_track(rng, T, k=68):
    return rng.normal(size=(k, 3)) * 40 + np.cumsum(rng.normal(size=(T, k, 3)), axis=0)


@pytest.mark.parametrize("T", [30, 140])
@pytest.mark.parametrize("make", [_smooth_track, _noisy_track])
def test_encode_decode_roundtrip(T, make):
    rng = np.random.default_rng(T)
    track = make(rng, T)
    q = srvf.srvf(track)
    assert q.shape == (T - 1, 68, 3)
    back = srvf.curve_from_srvf(q, track[0])
    rel = np.abs(back - track).max() / np.abs(track).max()
    assert rel <= 1e-6


def test_srvf_norm_is_curve_length():
    rng = np.random.default_rng(1)
    track = _noisy_track(rng, 30)
    steps = np.linalg.norm(np.diff(track, axis=0).reshape(29, -1), axis=1)
    assert np.isclose(srvf.curve_length(srvf.srvf(track)), steps.sum())


def test_zero_velocity_frames_give_zero_srvf_not_nan():
    track = np.zeros((10, 68, 3))
    track[5:] = 1.0  # one jump, other intervals still
    q = srvf.srvf(track)
    assert np.all(np.isfinite(q))
    assert np.count_nonzero(np.abs(q).sum(axis=(1, 2))) == 1
    np.testing.assert_allclose(srvf.curve_from_srvf(q, track[0]), track, atol=1e-12)
    unit, amp = srvf.to_unit(srvf.srvf(np.zeros((5, 68, 3))))
    assert amp == 0 and np.all(unit == 0)


def test_unit_and_amplitude_rejoin_batched():
    rng = np.random.default_rng(2)
    tracks = np.stack([_noisy_track(rng, 30) for _ in range(4)])
    q = srvf.srvf(tracks)
    unit, amp = srvf.to_unit(q)
    assert amp.shape == (4,)
    np.testing.assert_allclose(np.sum(unit**2, axis=(1, 2, 3)) / 29, 1.0)
    np.testing.assert_allclose(srvf.from_unit(unit, amp), q, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError):
        srvf.from_unit(unit, -amp)


def test_resample_keeps_path_and_endpoints():
    rng = np.random.default_rng(3)
    track = _smooth_track(rng, 30)
    q = srvf.srvf(track)
    for samples in (14, 59, 89):
        r = srvf.resample_srvf(q, samples)
        assert r.shape == (samples, 68, 3)
        end = srvf.curve_from_srvf(r, track[0])[-1]
        np.testing.assert_allclose(end, track[-1], atol=1e-9)
        # a smooth path is re-sampled without losing length: chords cut corners only slightly
        ratio = srvf.curve_length(r) / srvf.curve_length(q)
        assert 1 - (0.02 if samples < 29 else 0.005) < ratio <= 1 + 1e-9


def test_normalise_roundtrip_and_unit_norm():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(7, 68, 3)) * 30 + 100
    n = normalise(x)
    np.testing.assert_allclose(np.sum(n.shape**2, axis=(1, 2)), 1.0)
    np.testing.assert_allclose(n.shape.mean(axis=1), 0.0, atol=1e-12)
    np.testing.assert_allclose(denormalise(*n), x)


def test_motion_plays_on_another_face_scaled():
    rng = np.random.default_rng(5)
    track = _smooth_track(rng, 30)
    m = encode_motion(track)
    np.testing.assert_allclose(landmark_track(m, track[0]), track, atol=1e-9)
    # the same motion on a face twice the size moves twice as far
    other = landmark_track(m, 2 * track[0] + 7)
    np.testing.assert_allclose(other - other[0], 2 * (track - track[0]), atol=1e-9)
