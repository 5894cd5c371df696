"""Data-only baselines of the GAN evaluation, and the drift statistics, on small synthetic data."""

from __future__ import annotations

import numpy as np
import pytest
from _standins import LABELS, StandInGenerator, prototypes
from facemotion_runtime.compose import compose, start_landmarks
from facemotion_runtime.srvf import srvf, to_unit

from training.gan.drift import drift_stats, relative_slope, standalone_error
from training.gan.evaldata import displacements, neutral_of, synthetic_data
from training.gan.evaluate import composed_error, evaluate_rig, goals
from training.gan.generate import torch_callable


def replay_data():
    """Synthetic data whose training transitions start on their label's prototype (the start's offset faded out
    linearly, so the ends stay), so a generator that returns their SRVFs plays them back exactly."""
    data = synthetic_data(num_labels=4, subjects=4, per_pair=2, seed=0)
    tr = data.train
    starts = np.stack([start_landmarks(data.reference, int(a), tr.labels, tr.prototypes) - data.reference
                       for a in tr.start])
    fade = np.linspace(1.0, 0.0, tr.tracks.shape[1])[None, :, None, None]
    tr.tracks = (tr.tracks + fade * (starts - displacements(tr)[:, 0])[:, None]).astype(np.float32)
    tr.unit, tr.amplitude = to_unit(srvf(tr.tracks.astype(np.float64)))
    return data


def replay_generator(train):
    """A generator returning training transitions of the asked pair: the samples of one call cycle through them."""

    def gen(z, start, end):
        idx = np.empty(len(z), np.int64)
        for a, b in set(zip(start.tolist(), end.tolist())):
            rows = np.flatnonzero((start == a) & (end == b))
            pool = np.flatnonzero((train.start == a) & (train.end == b))
            rank = np.argsort(np.argsort(z[rows, 0]))
            idx[rows] = pool[rank % len(pool)]
        return train.unit[idx], train.amplitude[idx]

    return gen


def test_replay_generator_plays_the_training_transitions_back():
    data = replay_data()
    tr = data.train
    gen = replay_generator(tr)
    a, b = 1, 2
    got = compose(gen, data.reference, [a, b], 0, tr.labels, tr.prototypes, count=6) - data.reference
    pool = displacements(tr)[(tr.start == a) & (tr.end == b)]
    d = np.linalg.norm(got[:, None] - pool[None], axis=-1).mean(axis=(-1, -2))
    assert d.min(axis=1).max() < 1e-5  # every sample is one of the pair's training transitions
    assert sorted(d.argmin(axis=1)) == list(range(6))  # and each of them once


def test_training_replay_baseline_is_what_a_replaying_generator_scores():
    data = replay_data()
    per_pair = np.unique(np.stack([data.train.start, data.train.end], 1), axis=0, return_counts=True)[1]
    assert set(per_pair) == {6}  # 3 training subjects x 2 per pair: 12 samples cycle through each pair twice
    rec = evaluate_rig(data, {"replay": replay_generator(data.train)}, samples=12, compare_unanchored=False,
                       drift_detail=False)
    g = goals(rec, "replay")
    replay = rec["specificity_training_replay_mm"]
    assert rec["paths"]["replay"]["specificity_mean_mm"] == pytest.approx(replay, rel=1e-5)
    np.testing.assert_allclose(rec["paths"]["replay"]["curves"]["specificity"],
                               rec["specificity_training_replay_curve"], rtol=1e-5, atol=1e-9)
    assert g["specificity_ratio_vs_training_replay"] == pytest.approx(1.0, rel=1e-5)
    # the existing ratio gives the perfect generator more than 1: its denominator has more, closer candidates
    assert g["specificity_training_replay_ratio"] == pytest.approx(replay / rec["specificity_real_mm"])
    assert g["specificity_ratio"] == pytest.approx(g["specificity_training_replay_ratio"], rel=1e-5)
    assert g["specificity_training_replay_ratio"] > 1.0
    # the frame-0 floor bounds the frame-0 score of any generator starting on the prototypes
    assert 0 < g["specificity_frame0_floor_mm"] <= rec["paths"]["replay"]["curves"]["specificity"][0] + 1e-9


def test_frame0_floor_is_the_prototype_to_nearest_held_out_start():
    data = synthetic_data(num_labels=4, subjects=4, per_pair=2, seed=0)
    rec = evaluate_rig(data, {}, samples=4)
    te, ref = data.test, data.reference
    scale = data.train.neutral_scale_mm
    from training.gan.evaluate import eval_pairs
    want = []
    for a, b in eval_pairs(4):
        held = (te.tracks - neutral_of(te, te.subject)[:, None])[(te.start == a) & (te.end == b)]
        start = start_landmarks(ref, a, data.train.labels, data.train.prototypes) - ref
        want.append(min(np.linalg.norm(h[0] - start, axis=-1).mean() for h in held) * scale)
    assert rec["specificity_frame0_floor_mm"] == pytest.approx(np.mean(want))


def test_drift_stats_flag_a_trend_and_divide_out_the_label_pairs():
    assert relative_slope([1.0, 1.0, 1.0, 1.0]) == pytest.approx(0.0, abs=1e-12)
    assert relative_slope([1.0, 2.0, 3.0]) == pytest.approx(0.5)  # slope 1 over a mean of 2
    hard_last = [1.0, 1.2, 1.1, 1.2, 3.0]  # one hard label pair at the end, no trend otherwise
    alone = [1.0, 1.0, 0.95, 1.0, 2.5]  # the same pairs alone from their true starts
    st = drift_stats(hard_last, alone)
    assert st["ratio_vs_alone"] == pytest.approx(1.2)  # 3.0 / 2.5 against 1.0 / 1.0
    assert st["composed_to_alone"][0] == pytest.approx(1.0)
    assert st["last_to_second_vs_alone"] == pytest.approx(1.2 / 1.2)  # no growth after the first transition
    assert st["last3_to_first3"] == pytest.approx(np.mean(hard_last[-2:]) / np.mean(hard_last[:2]))
    growing = drift_stats([1.0, 1.5, 2.0, 2.5, 3.0], [1.0] * 5)
    assert growing["composed_to_alone_slope_after_first"] > 0.1 and growing["ratio_vs_alone"] == pytest.approx(3.0)


@pytest.mark.parametrize("anchor", [True, False])
def test_apex_anchor_forgets_all_but_the_previous_transition(anchor):
    """With the apex anchor transition i depends on the noise of transitions i-1 and i only: an offset cannot
    accumulate over a sequence. Without it every later transition carries the earlier ones."""
    gen = torch_callable(StandInGenerator(seed=0).eval())
    neutral = np.random.default_rng(1).normal(size=(68, 3)) * 30
    seq, protos = [1, 3, 5, 2, 4, 6], prototypes()
    z = np.random.default_rng(2).standard_normal((1, 5, 128)).astype(np.float32)
    z2 = z.copy()
    z2[0, 0] += 1.0  # only the first transition's noise changes
    a = compose(gen, neutral, seq, None, LABELS, protos, z=z, anchor_apex=anchor)
    b = compose(gen, neutral, seq, None, LABELS, protos, z=z2, anchor_apex=anchor)
    first, second, later = slice(1, 30), slice(30, 59), slice(59, None)
    assert np.abs(a[first] - b[first]).max() > 1e-3 and np.abs(a[second] - b[second]).max() > 1e-3
    if anchor:
        np.testing.assert_allclose(a[later], b[later], atol=1e-9)
    else:
        assert np.abs(a[later] - b[later]).max() > 1e-3


def test_alone_error_shares_the_composed_noise():
    """Each transition played alone gets the noise it has in the composed sequence: the first transition (both
    from the ground-truth start) scores the same, later ones start elsewhere and differ."""
    data = synthetic_data(num_labels=4, subjects=4, per_pair=1, seed=0)
    gen = torch_callable(StandInGenerator(num_labels=4, seed=0).eval())
    tr, scale = data.train, data.train.neutral_scale_mm
    comp = composed_error(gen, data.composed_long[:2], tr.labels, tr.prototypes, 7, 3, scale)
    alone = standalone_error(gen, data.composed_long[:2], tr.labels, tr.prototypes, 7, 3, scale)
    assert comp.shape == alone.shape == (1 + 29 * 10,)
    np.testing.assert_allclose(alone[:30], comp[:30], rtol=1e-6)  # float32 generator, other batch sizes
    assert np.abs(alone[30:] - comp[30:]).max() > 1e-3
    other = standalone_error(gen, data.composed_long[:2], tr.labels, tr.prototypes, 8, 3, scale)
    assert np.abs(other[:30] - comp[:30]).max() > 1e-6  # another seed: other noise
