"""Generation on top of a generator callable: transitions, composed sequences, interpolation, diversity."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from facemotion_runtime import errors, sphere
from facemotion_runtime.motion import encode_motion
from facemotion_runtime.normalise import normalise

from training.gan import generate as g
from training.gan.models import ExportGenerator, Generator, ModelConfig
from training.toy import base_face

LABELS = ["neutral", "a", "b", "c"]


@pytest.fixture(scope="module")
def gen():
    torch.manual_seed(0)
    p = torch.from_numpy(sphere.normalise_point(np.random.default_rng(0).normal(size=(29, 68, 3)))).float()
    G = Generator(ModelConfig(num_labels=len(LABELS)), p)
    torch.nn.init.normal_(G.out.weight, std=0.2)  # an untrained net with visible motions
    return g.torch_callable(ExportGenerator(G, np.log(0.05), 0.3).eval())


@pytest.fixture(scope="module")
def face():
    neutral = base_face()
    protos = np.random.default_rng(1).normal(scale=0.01, size=(len(LABELS), 68, 3))
    protos[0] = 0
    return neutral, protos


def test_transition_starts_at_prototype_and_plays_the_motion(gen, face):
    neutral, protos = face
    track = g.transition(gen, neutral, "a", "b", 7, LABELS, protos)
    assert track.shape == (30, 68, 3)
    scale = normalise(neutral).scale
    np.testing.assert_allclose(track[0], neutral + protos[1] * scale, atol=1e-9)
    unit, amp = g.sample_motions(gen, 1, 2, 1, 7)
    back = encode_motion(track, reference=neutral)
    np.testing.assert_allclose(back.unit, unit[0], atol=1e-6)
    np.testing.assert_allclose(back.amplitude, amp[0], rtol=1e-6)
    # neutral start: the neutral itself; the same seed gives the same motion
    t0 = g.transition(gen, neutral, "neutral", "c", 3, LABELS, protos)
    np.testing.assert_allclose(t0[0], neutral, atol=1e-9)
    np.testing.assert_array_equal(t0, g.transition(gen, neutral, 0, 3, 3, LABELS, protos))


def test_composed_sequence_chains_transitions(gen, face):
    neutral, protos = face
    seq = ["neutral", "a", "c", "b", "a"]
    out = g.compose(gen, neutral, seq, 11, LABELS, protos)
    assert out.shape == (1 + 29 * 4, 68, 3)
    z = g.noise(11, 1, 4)
    cur = neutral
    for i, (a, b) in enumerate(zip(seq[:-1], seq[1:])):
        unit, amp = gen(z[:, i], np.array([LABELS.index(a)]), np.array([LABELS.index(b)]))
        part = g.transition(gen, neutral, a, b, 0, LABELS, protos, start_config=cur)  # shape check only
        assert part.shape == (30, 68, 3)
        seg = out[29 * i: 29 * i + 30]
        np.testing.assert_allclose(seg[0], cur, atol=1e-9)  # starts at the previous end
        np.testing.assert_allclose(encode_motion(seg, reference=neutral).unit, unit[0], atol=1e-6)
        cur = seg[-1]
    batch = g.compose(gen, neutral, seq, 11, LABELS, protos, count=3)
    np.testing.assert_allclose(batch[0], out, atol=1e-3)  # float32 batched kernels differ slightly
    with pytest.raises(errors.InputError):
        g.compose(gen, neutral, ["a"], 0, LABELS, protos)


def test_interpolation_follows_the_geodesic(gen, face):
    neutral, protos = face
    tracks = g.interpolate(gen, neutral, "a", "b", 1, 2, 5, LABELS, protos)
    assert tracks.shape == (5, 30, 68, 3)
    np.testing.assert_allclose(tracks[0], g.transition(gen, neutral, "a", "b", 1, LABELS, protos), atol=1e-5)
    np.testing.assert_allclose(tracks[-1], g.transition(gen, neutral, "a", "b", 2, LABELS, protos), atol=1e-5)
    q = encode_motion(tracks, reference=neutral).unit
    d = sphere.distance(q[0], q)
    assert np.all(np.diff(d) > 0)  # moves monotonically away from the first motion
    np.testing.assert_allclose(d[2], 0.5 * d[-1], rtol=1e-5)  # the midpoint is halfway


def test_seeds_give_different_motions_and_labels_are_checked(gen, face):
    neutral, protos = face
    tracks = g.transition(gen, neutral, "b", "c", 5, LABELS, protos, count=6)
    size = np.linalg.norm(tracks[:, -1] - tracks[:, 0], axis=-1).mean()
    assert g.pairwise_distance(tracks) > 0.05 * size
    with pytest.raises(errors.LabelError, match="unknown label"):
        g.transition(gen, neutral, "b", "smile", 0, LABELS, protos)
    with pytest.raises(errors.LabelError):
        g.transition(gen, neutral, 9, 0, 0, LABELS, protos)
