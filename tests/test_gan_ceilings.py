"""The ceiling analysis of issue 14: real motions replayed from the prototype, and end clipping."""

from __future__ import annotations

import numpy as np

from training.gan.ceilings import clip_ends, from_prototype


def _tracks(n=5, frames=30, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, frames, 68, 3)) * 0.01, rng.normal(size=(3, 68, 3)) * 0.05


def test_from_prototype_starts_on_the_prototype_and_keeps_beta_of_the_offset_at_the_end():
    disp, protos = _tracks()
    start = np.array([0, 1, 2, 1, 0])
    for beta in (0.0, 0.5, 1.0):
        moved = from_prototype(disp, start, protos, beta)
        np.testing.assert_allclose(moved[:, 0], protos[start], atol=1e-12)
        np.testing.assert_allclose(moved[:, -1], disp[:, -1] + beta * (protos[start] - disp[:, 0]), atol=1e-12)
    rigid = from_prototype(disp, start, protos, 1.0)  # beta 1: the same move, shifted
    np.testing.assert_allclose(np.diff(rigid, axis=1), np.diff(disp, axis=1), atol=1e-12)


def test_clip_ends_pulls_only_ends_outside_the_ball_onto_its_surface():
    disp, protos = _tracks()
    target = protos[0]
    dist = np.linalg.norm((disp[:, -1] - target).reshape(5, -1), axis=1)
    radius = float(np.median(dist))
    out = clip_ends(disp, target, radius)
    after = np.linalg.norm((out[:, -1] - target).reshape(5, -1), axis=1)
    inside = dist <= radius
    np.testing.assert_allclose(out[inside], disp[inside], atol=1e-12)
    np.testing.assert_allclose(after[~inside], radius, rtol=1e-9)
    np.testing.assert_allclose(out[:, 0], disp[:, 0], atol=1e-12)  # the start does not move
