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


def test_the_replay_generator_returns_training_motions_of_the_requested_pair():
    from training.gan.ceilings import replay_generator
    from training.gan.evaldata import synthetic_data

    train = synthetic_data().train
    gen = replay_generator(train)
    rng = np.random.default_rng(1)
    s, e = np.array([0, 1, 2, 3, 0]), np.array([1, 2, 3, 4, 4])
    z = rng.standard_normal((5, 128)).astype(np.float32)
    unit, amp = gen(z, s, e)
    for r in range(5):  # each row is one of its own pair's training rows, exactly
        rows = np.flatnonzero((train.start == s[r]) & (train.end == e[r]))
        hit = [i for i in rows if np.array_equal(train.unit[i].astype(np.float32), unit[r])]
        assert hit and np.isclose(train.amplitude[hit[0]], amp[r])
    again, _ = gen(z, s, e)
    np.testing.assert_array_equal(again, unit)  # the noise picks the row: deterministic


def test_the_composed_ceiling_scores_the_replayed_training_motions_like_a_generator():
    from training.gan.ceilings import composed_ceiling
    from training.gan.evaldata import synthetic_data

    out = composed_ceiling(synthetic_data(), samples=4)
    comp = out["composed_error_by_transition_10_mm"]
    assert len(comp) == 10 and np.all(np.isfinite(comp)) and min(comp) > 0
    assert np.isclose(out["composed_ratio_10"], comp[-1] / comp[0])
    # the first transition starts on the ground truth in both plays: composed and alone agree there
    assert np.isclose(out["alone_error_by_transition_10_mm"][0], comp[0])
