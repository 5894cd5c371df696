"""The landmark fit (issue 14 goal 3) and the uniform-Laplacian smoothing / roughness (goal 4), numpy side
against scipy, on the procedural rig (no ../shared)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from facemotion_runtime.errors import ModelError
from facemotion_runtime.landmark_fit import LANDMARK_FIT_FORMAT, LandmarkFit, load_landmark_fit
from facemotion_runtime.surface_smooth import MeshLaplacian


@pytest.fixture(scope="module")
def rig():
    from training.data.procedural import make_rig

    return make_rig()


@pytest.fixture(scope="module")
def weights(rig):
    from export.landmark_fit import correction_weights

    return correction_weights(rig.neutral, rig.faces, rig.landmarks, 16.0)


def test_laplacian_matches_scipy_and_smoothing_lowers_roughness(rig):
    from export.landmark_fit import uniform_laplacian

    n = rig.num_vertices
    lap = MeshLaplacian(rig.faces, n)
    big = uniform_laplacian(rig.faces, n)
    rw = sp.diags(1.0 / big.diagonal()) @ big  # I - D^-1 A
    rng = np.random.default_rng(0)
    d = rng.normal(size=(3, n, 3)).astype(np.float32)
    np.testing.assert_allclose(lap.apply(d), np.stack([rw @ x for x in d]), atol=1e-5)
    np.testing.assert_allclose(lap.apply(d[0]), rw @ d[0], atol=1e-5)
    smooth_field = np.tile(rig.expression_deltas(rig.weights({"jawOpen": 0.8}))[None], (3, 1, 1))
    lumpy = smooth_field + rng.normal(0, 1.0, smooth_field.shape)
    r_smooth, r_lumpy = lap.roughness(smooth_field), lap.roughness(lumpy, np.linalg.norm(smooth_field, axis=-1) > 0.1)
    assert np.all(r_lumpy > 3 * r_smooth)
    after = lap.roughness(lap.smooth(lumpy, 2, 1.0), np.linalg.norm(smooth_field, axis=-1) > 0.1)
    assert np.all(after < 0.5 * r_lumpy)
    const = np.ones((1, n, 3), np.float32)
    np.testing.assert_allclose(lap.smooth(const, 3, 0.7), const, atol=1e-6)


def test_isolated_vertices_have_zero_laplacian():
    faces = np.array([[0, 1, 2]])
    lap = MeshLaplacian(faces, 4)
    d = np.arange(12, dtype=np.float32).reshape(1, 4, 3)
    out = lap.apply(d)
    assert np.all(out[0, 3] == 0) and np.allclose(out[0, 0], d[0, 0] - d[0, 1:3].mean(0))
    np.testing.assert_allclose(lap.smooth(d, 2)[0, 3], d[0, 3])


def test_weights_are_an_interpolating_bounded_partition(rig, weights):
    from export.landmark_fit import stored

    lm = np.asarray(rig.landmarks)
    np.testing.assert_array_equal(weights[lm], np.eye(len(lm)))
    assert weights.min() >= -1e-9 and weights.max() <= 1 + 1e-9  # screened harmonic: maximum principle
    assert weights.sum(1).max() <= 1 + 1e-6
    np.testing.assert_array_equal(stored(weights)[lm].astype(np.float64), np.eye(len(lm)))
    far = np.linalg.norm(rig.neutral[:, None] - rig.neutral[lm][None], axis=-1).min(1) > 60
    assert far.any() and weights[far].sum(1).mean() < 0.02  # the correction fades out away from the landmarks


def test_fit_puts_landmarks_on_target_and_spreads_smoothly(rig, weights):
    from export.landmark_fit import stored

    lm = np.asarray(rig.landmarks)
    truth = rig.expression_deltas(np.stack([rig.weights({"jawOpen": 0.6, "mouthSmile_L": 0.5}),
                                            rig.weights({"browInnerUp_L": 1.0})])).astype(np.float32)
    decoded = 0.7 * truth  # a decoder that under-shoots everywhere
    fit = LandmarkFit(stored(weights), lm)
    out = fit.apply(decoded, truth[:, lm])
    assert np.linalg.norm(decoded[:, lm] - truth[:, lm], axis=-1).max() > 1.0
    assert np.linalg.norm(out[:, lm] - truth[:, lm], axis=-1).max() < 1e-3
    err = lambda x: np.linalg.norm(x - truth, axis=-1).mean()  # noqa: E731
    assert err(out) < err(decoded)
    lap = MeshLaplacian(rig.faces, rig.num_vertices)
    moving = np.linalg.norm(truth, axis=-1) > 0.1
    assert lap.roughness(out, moving).mean() < 1.5 * lap.roughness(truth, moving).mean()
    np.testing.assert_array_equal(fit.apply(np.zeros((0, rig.num_vertices, 3), np.float32), truth[:0, lm]).shape,
                                  (0, rig.num_vertices, 3))


def _write(path, **arrays):
    with open(path, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    return path


def test_load_refuses_foreign_or_mismatched_files(tmp_path):
    lm = np.arange(68)
    good = _write(tmp_path / "landmark_fit.npz", format=np.asarray(LANDMARK_FIT_FORMAT),
                  weights=np.zeros((100, 68), np.float16), landmarks=lm)
    fit = load_landmark_fit(good, landmarks=lm, num_vertices=100)
    assert fit.weights.dtype == np.float32 and fit.weights.shape == (100, 68)
    with pytest.raises(ModelError, match="does not fit"):
        load_landmark_fit(good, landmarks=lm + 1, num_vertices=100)
    with pytest.raises(ModelError, match="does not fit"):
        load_landmark_fit(good, landmarks=lm, num_vertices=101)
    other = _write(tmp_path / "other.npz", format=np.asarray("something-else"), weights=np.zeros((3, 68)),
                   landmarks=lm)
    with pytest.raises(ModelError, match="format"):
        load_landmark_fit(other)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ModelError, match="not a facemotion landmark fit"):
        load_landmark_fit(tmp_path / "junk.npz")
    with pytest.raises(ModelError, match="weights must be"):
        LandmarkFit(np.zeros((10, 5)), lm)


def test_corrected_shapes_make_the_linear_decode_one_product(rig, weights):
    """``c D' + W x`` (``D'`` = corrected_shapes, formed a block of vertices at a time) is the fit applied to
    ``c D``: ``c D + W (x - (c D)[landmarks])``, on the procedural face (5,094 vertices: 3 blocks)."""
    from export.landmark_fit import stored

    lm = np.asarray(rig.landmarks)
    fit = LandmarkFit(stored(weights), lm)
    rng = np.random.default_rng(7)
    shapes = rng.normal(size=(6, rig.num_vertices * 3)).astype(np.float32)
    corrected = fit.corrected_shapes(shapes)
    s = shapes.reshape(6, -1, 3).astype(np.float64)
    ref = s - np.einsum("vk,skc->svc", fit.weights.astype(np.float64), s[:, lm])
    np.testing.assert_allclose(corrected.reshape(6, -1, 3), ref, atol=1e-5)
    c = rng.normal(size=(4, 6)).astype(np.float32)
    x = rng.normal(size=(4, len(lm), 3)).astype(np.float32)
    applied = fit.apply((c @ shapes).reshape(4, -1, 3), x)
    one = (c @ corrected).reshape(4, -1, 3) + np.einsum("vk,tkc->tvc", fit.weights, x)
    np.testing.assert_allclose(one, applied, atol=1e-4)
