"""facemotion_runtime.compose: the one composition of generated transitions, on stand-in generators.

The ONNX stand-in runs through ``onnx_callable``, its torch module (same weights) through
``training.gan.generate.torch_callable``; both go through the same numpy code.
"""

from __future__ import annotations

import numpy as np
import onnxruntime as ort
import pytest
from _standins import LABELS, StandInGenerator, cached_models, face_mesh, prototypes
from facemotion_runtime import FaceMotion, sphere
from facemotion_runtime import compose as c
from facemotion_runtime.errors import InputError, LabelError
from facemotion_runtime.motion import encode_motion, landmark_track
from facemotion_runtime.normalise import normalise
from facemotion_runtime.srvf import from_unit, resample_srvf, to_unit

from training.gan import metrics
from training.gan.generate import torch_callable


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    return cached_models(tmp_path_factory)


@pytest.fixture(scope="module")
def gen(models):
    return c.onnx_callable(ort.InferenceSession(str(models / "generator.onnx"), providers=["CPUExecutionProvider"]))


@pytest.fixture(scope="module")
def neutral():
    v, _, lm = face_mesh()
    return v[lm]


def _apex(neutral, label):
    protos = prototypes()
    return neutral.copy() if LABELS[label] == "neutral" else neutral + protos[label] * normalise(neutral).scale


def _by_hand(gen, neutral, ids, seed, frames, anchor=True, apex=True):
    """The composition written out step by step, one transition after the other (no batching tricks)."""
    k = len(ids) - 1
    z = np.random.default_rng(seed).standard_normal((k, 128)).astype(np.float32)
    q, amp = gen(z, np.asarray(ids[:-1]), np.asarray(ids[1:]))
    start = _apex(neutral, ids[0])
    parts = [start[None]]
    for i in range(k):
        full = from_unit(sphere.normalise_point(q[i]), np.maximum(np.float64(amp[i]), 0.0))
        if frames != 30:
            full = resample_srvf(full, frames - 1)
        track = landmark_track(to_unit(full), start, reference=neutral)
        if apex:  # the start's offset from the start label's apex, removed linearly along the transition
            track = track + np.linspace(0.0, 1.0, frames)[:, None, None] * (_apex(neutral, ids[i]) - track[0])
        if anchor and LABELS[ids[i + 1]] == "neutral":
            track = track + np.linspace(0.0, 1.0, frames)[:, None, None] * (neutral - track[-1])
        parts.append(track[1:])
        start = track[-1]
    return np.concatenate(parts)


@pytest.mark.parametrize("names,seed,frames", [(["neutral", "bareteeth", "eyebrow", "lips_up", "neutral"], 0, 30),
                                               (["eyebrow", "mouth_open", "neutral", "high_smile"], 3, 12),
                                               (["cheeks_in", "neutral"], 5, 45)])
def test_compose_equals_the_step_by_step_recomputation(gen, neutral, names, seed, frames):
    """Pins the composition bit for bit: any change of noise, start, re-sampling, integration or anchoring fails."""
    ids = [LABELS.index(n) for n in names]
    track = c.compose(gen, neutral, names, seed, LABELS, prototypes(), frames=frames)
    assert track.shape == ((len(names) - 1) * (frames - 1) + 1, 68, 3)
    np.testing.assert_array_equal(track, _by_hand(gen, neutral, ids, seed, frames))
    free = c.compose(gen, neutral, names, seed, LABELS, prototypes(), frames=frames, anchor_neutral=False)
    np.testing.assert_array_equal(free, _by_hand(gen, neutral, ids, seed, frames, anchor=False))
    loose = c.compose(gen, neutral, names, seed, LABELS, prototypes(), frames=frames, anchor_neutral=False,
                      anchor_apex=False)
    np.testing.assert_array_equal(loose, _by_hand(gen, neutral, ids, seed, frames, anchor=False, apex=False))


def _biased(gen, neutral, bias):
    """``gen`` whose every motion overshoots: played on ``neutral`` it ends ``bias`` (mm) further."""

    def call(z, start, end):
        m = c.motions(gen, start, end, z)
        track = landmark_track(m, np.broadcast_to(neutral, (len(z), 68, 3)), reference=neutral)
        track = track + np.linspace(0, 1, track.shape[1])[:, None, None] * bias
        back = encode_motion(track, reference=neutral)
        return back.unit.astype(np.float32), back.amplitude.astype(np.float32)

    return call


def test_ends_that_miss_the_apex_do_not_carry_into_the_next_transition(gen, neutral):
    """Drift: every generated end misses its apex by the same offset. Without the apex anchor the offset adds
    up over a 10-transition sequence; with it every seam sits at the same distance from its label's apex."""
    names = ["bareteeth", "eyebrow", "lips_up", "mouth_open", "high_smile", "cheeks_in", "mouth_side", "eyebrow",
             "lips_up", "bareteeth", "mouth_open"]
    ids = [LABELS.index(n) for n in names]
    bias = np.zeros((68, 3))
    bias[:, 1] = 0.3  # a constant 0.3 mm miss
    biased = _biased(gen, neutral, bias)
    exact = c.compose(gen, neutral, names, 4, LABELS, prototypes())
    apexes = np.stack([_apex(neutral, i) for i in ids[1:]])
    for anchored in (True, False):
        track = c.compose(biased, neutral, names, 4, LABELS, prototypes(), anchor_apex=anchored)
        miss = np.linalg.norm(track[29::29] - exact[29::29], axis=-1).mean(-1)  # seams vs the unbiased run
        if anchored:
            np.testing.assert_allclose(miss, np.linalg.norm(bias, axis=-1).mean(), rtol=0.05)  # flat: no drift
        else:
            assert miss[-1] > 8 * miss[0]  # the offset accumulates
    # the unbiased generator's seams lie at the ends its motions reach from each start label's apex
    reach = np.stack([c.transition(gen, neutral, a, b, 4, LABELS, prototypes(), z=c.noise(4, 10)[j])[-1]
                      for j, (a, b) in enumerate(zip(ids[:-1], ids[1:]))])
    np.testing.assert_allclose(exact[29::29], reach, atol=1e-5)  # float32 generator, other batch
    assert np.linalg.norm(reach - apexes, axis=-1).mean() > 0  # (they are generated ends, not the prototypes)


def test_facemotion_landmark_track_is_the_composition(models, gen, neutral):
    fm = FaceMotion.load(models, threads=1)
    names = ["neutral", "mouth_open", "bareteeth", "neutral"]
    track, labels = fm.landmark_track(names, seed=7, frames=20)
    np.testing.assert_array_equal(track, c.compose(gen, fm.face.vertices[fm.landmark_indices], names, 7, LABELS,
                                                   prototypes(), frames=20))
    assert labels == c.frame_labels(names, 20) and len(labels) == len(track)
    assert labels[:10] == ["neutral"] * 10 and labels[10] == "mouth_open" and labels[-1] == "neutral"


def test_batched_samples_are_the_single_draws(gen, neutral):
    names, n = ["bareteeth", "eyebrow", "neutral"], 4
    batch = c.compose(gen, neutral, names, 11, LABELS, prototypes(), count=n)
    assert batch.shape == (n, 59, 68, 3)
    z = c.noise(11, n, 2)
    for j in range(n):  # sample j is the sequence of its own noise rows (one generator call per sample)
        one = c.compose(gen, neutral, names, None, LABELS, prototypes(), z=z[j])
        np.testing.assert_allclose(batch[j], one, atol=1e-5)
    np.testing.assert_allclose(batch[0], c.compose(gen, neutral, names, 11, LABELS, prototypes()), atol=1e-5)
    assert metrics.mean_pairwise(batch) > 1e-2  # the samples differ
    np.testing.assert_allclose(batch[:, -1], np.broadcast_to(neutral, (n, 68, 3)), atol=1e-9)  # anchored


def test_transition_starts_at_prototype_and_plays_the_motion(gen, neutral):
    protos = prototypes()
    track = c.transition(gen, neutral, "bareteeth", "eyebrow", 7, LABELS, protos)
    assert track.shape == (30, 68, 3)
    np.testing.assert_allclose(track[0], neutral + protos[1] * normalise(neutral).scale, atol=1e-9)
    m = c.motions(gen, [1], [3], c.noise(7, 1))
    back = encode_motion(track, reference=neutral)
    np.testing.assert_allclose(back.unit, m.unit[0], atol=1e-6)
    np.testing.assert_allclose(back.amplitude, m.amplitude[0], rtol=1e-6)
    t0 = c.transition(gen, neutral, "neutral", "lips_up", 3, LABELS, protos)
    np.testing.assert_array_equal(t0[0], neutral)
    np.testing.assert_array_equal(t0, c.transition(gen, neutral, 0, 6, 3, LABELS, protos))  # ids or names
    s = neutral + 1.5
    np.testing.assert_array_equal(c.transition(gen, neutral, 0, 6, 3, LABELS, protos, start=s)[0], s)


def test_torch_module_and_its_onnx_export_compose_alike(gen, neutral):
    torch_gen = torch_callable(StandInGenerator(seed=0).eval())  # the weights the stand-in ONNX was exported from
    names = ["neutral", "high_smile", "mouth_side"]
    a = c.compose(torch_gen, neutral, names, 2, LABELS, prototypes(), count=3)
    b = c.compose(gen, neutral, names, 2, LABELS, prototypes(), count=3)
    assert np.abs(b - neutral).max() > 1.0  # the motion is visible (mm)
    np.testing.assert_allclose(a, b, atol=1e-4)


def test_interpolate_seeds_follows_the_geodesic(gen, neutral):
    protos = prototypes()
    tracks = c.interpolate_seeds(gen, neutral, "bareteeth", "mouth_up", 1, 2, LABELS, protos, steps=5)
    assert tracks.shape == (5, 30, 68, 3)
    np.testing.assert_allclose(tracks[0], c.transition(gen, neutral, "bareteeth", "mouth_up", 1, LABELS, protos),
                               atol=1e-5)
    np.testing.assert_allclose(tracks[-1], c.transition(gen, neutral, "bareteeth", "mouth_up", 2, LABELS, protos),
                               atol=1e-5)
    q = encode_motion(tracks, reference=neutral).unit
    d = sphere.distance(q[0], q)
    assert np.all(np.diff(d) > 0)  # moves monotonically away from the first motion
    np.testing.assert_allclose(d[2], 0.5 * d[-1], rtol=1e-5)  # the midpoint is halfway


def test_interpolate_pairs_blends_two_transitions(gen, neutral):
    protos = prototypes()
    tracks = c.interpolate(gen, neutral, ("neutral", "cheeks_in"), ("eyebrow", "mouth_open"), 4, LABELS, protos,
                           steps=3, frames=10)
    assert tracks.shape == (3, 10, 68, 3)
    np.testing.assert_allclose(tracks[0], c.transition(gen, neutral, "neutral", "cheeks_in", 4, LABELS, protos,
                                                       frames=10), atol=1e-5)
    np.testing.assert_allclose(tracks[-1], c.transition(gen, neutral, "eyebrow", "mouth_open", 4, LABELS, protos,
                                                        frames=10), atol=1e-5)
    start = c.start_landmarks(neutral, LABELS.index("eyebrow"), LABELS, protos)
    np.testing.assert_allclose(tracks[1, 0], 0.5 * (neutral + start), atol=1e-9)


def test_label_and_argument_errors(gen, neutral):
    with pytest.raises(LabelError, match="unknown label 'smirk'; valid labels: neutral, bareteeth"):
        c.compose(gen, neutral, ["neutral", "smirk"], 0, LABELS, prototypes())
    with pytest.raises(LabelError, match="outside 0..12"):
        c.transition(gen, neutral, 13, 0, 0, LABELS, prototypes())
    with pytest.raises(InputError, match="at least two labels"):
        c.compose(gen, neutral, ["neutral"], 0, LABELS, prototypes())
    with pytest.raises(InputError, match=">= 2"):
        c.compose(gen, neutral, ["neutral", "eyebrow"], 0, LABELS, prototypes(), frames=1)
    with pytest.raises(InputError, match="steps"):
        c.interpolate_seeds(gen, neutral, "neutral", "eyebrow", 0, 1, LABELS, prototypes(), steps=1)
    with pytest.raises(InputError, match="label pairs"):
        c.interpolate(gen, neutral, ("neutral",), ("neutral", "eyebrow"), 0, LABELS, prototypes())


def test_facemotion_interpolate_seeds_ends_on_the_two_seeds(models):
    fm = FaceMotion.load(models, threads=1)
    mix = fm.interpolate_seeds(("neutral", "mouth_open"), 1, 2, steps=4, frames=10)
    assert len(mix) == 4 and all(s.num_frames == 10 for s in mix)
    a = fm.generate(["neutral", "mouth_open"], seed=1, frames=10)
    b = fm.generate(["neutral", "mouth_open"], seed=2, frames=10)
    np.testing.assert_allclose(mix[0].vertices, a.vertices, atol=1e-3)
    np.testing.assert_allclose(mix[-1].vertices, b.vertices, atol=1e-3)
    assert np.abs(a.vertices - b.vertices).max() > 1e-2  # two seeds, two motions
    assert mix[1].labels[0] == "mouth_open:seed1:0.67+seed2:0.33"


def test_variety_scales_the_noise_and_zero_gives_one_motion_per_pair(gen, neutral):
    protos = prototypes()
    full = c.compose(gen, neutral, [0, 2, 3], 7, LABELS, protos, count=4)
    np.testing.assert_array_equal(c.compose(gen, neutral, [0, 2, 3], 7, LABELS, protos, count=4, variety=1.0), full)
    z = c.noise(7, 4, 2)
    half = c.compose(gen, neutral, [0, 2, 3], 7, LABELS, protos, count=4, variety=0.5)
    np.testing.assert_allclose(half, c.compose(gen, neutral, [0, 2, 3], None, LABELS, protos, count=4, z=z * 0.5))
    spread = lambda t: float(np.linalg.norm(t - t.mean(axis=0), axis=-1).mean())  # noqa: E731
    assert spread(half) < spread(full)
    typical = c.compose(gen, neutral, [0, 2, 3], 7, LABELS, protos, count=4, variety=0.0)
    np.testing.assert_allclose(typical, np.broadcast_to(typical[0], typical.shape), atol=1e-12)
    for bad in (-0.1, 1.5, float("nan"), "x"):
        with pytest.raises(InputError, match="variety must be"):
            c.noise(0, 1, variety=bad)


def test_facemotion_variety_reaches_every_generation_path(models):
    fm = FaceMotion.load(models, threads=1)
    a = fm.landmark_track(["neutral", LABELS[2]], seed=3)[0]
    fm.variety = 0.0
    b = fm.landmark_track(["neutral", LABELS[2]], seed=3)[0]
    np.testing.assert_allclose(fm.landmark_track(["neutral", LABELS[2]], seed=4)[0], b, atol=1e-9)
    assert not np.allclose(a, b)
    seq = fm.interpolate_seeds(("neutral", LABELS[2]), 1, 2, steps=2)
    np.testing.assert_allclose(seq[0].vertices, seq[1].vertices, atol=1e-4)  # both seeds: the typical motion
    with pytest.raises(InputError, match="variety must be"):
        fm.variety = 2.0
    assert fm.variety == 0.0
