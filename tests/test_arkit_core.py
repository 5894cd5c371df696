"""ARKit core: the bounded least-squares solver (against scipy), the 53 -> 52 name mapping, compact storage.

Runs on the procedural rig (no ../shared): it has ICT-FaceKit's 53 shape names.
"""

from __future__ import annotations

import numpy as np
import pytest
from facemotion_runtime.arkit_names import ARKIT_INDEX, ARKIT_NAMES
from facemotion_runtime.arkit_rig import MAX_STORAGE_ERROR_MM, ArkitRig, arkit_source, arkit_weights
from facemotion_runtime.arkit_solve import BoundedLeastSquares, solve_box_qp
from scipy.optimize import lsq_linear


@pytest.fixture(scope="module")
def rig():
    from training.data.procedural import make_rig

    return make_rig()


@pytest.fixture(scope="module")
def arkit(rig):
    return ArkitRig.from_named(rig.shape_names, rig.shape_deltas, rig.landmarks, "procedural")


def _scipy(a, b, ridge=0.0):
    s = a.shape[1]
    aa = np.vstack([a, np.sqrt(ridge) * np.eye(s)]) if ridge else a
    return np.array([lsq_linear(aa, np.concatenate([bb, np.zeros(s)]) if ridge else bb, bounds=(0, 1),
                                method="bvls", tol=1e-12).x for bb in b])


@pytest.mark.parametrize("shape", [(204, 52), (60, 52), (500, 12)])
def test_solver_matches_scipy_on_random_problems(shape):
    rng = np.random.default_rng(shape[0])
    m, s = shape
    a = rng.normal(size=(m, s)) * rng.uniform(0.01, 3.0, s)
    a[:, : s // 4] += 0.9 * a[:, s // 4: 2 * (s // 4)]  # strongly correlated columns
    truth = rng.uniform(-0.6, 1.6, (40, s))  # many weights outside [0, 1]: active bounds
    b = truth @ a.T + 0.1 * rng.normal(size=(40, m))
    w = BoundedLeastSquares(a).solve(b)
    ref = _scipy(a, b)
    assert w.shape == (40, s) and w.dtype == np.float32
    assert w.min() >= 0.0 and w.max() <= 1.0
    assert np.abs(w - ref).max() < 1e-5
    assert ((ref == 0) | (ref == 1)).mean() > 0.2  # the bounds were really active


def test_both_reduced_systems_match_scipy(monkeypatch):
    """Frames with few bounds active take the multipliers' system, frames with most active the free
    variables' system (:class:`BoxQP`): both give scipy's weights, by the active-set steps alone (the
    projected-gradient fallback is not called)."""
    from facemotion_runtime import arkit_solve

    def no_fallback(*args, **kwargs):
        raise AssertionError("the active-set steps did not reach the KKT point")

    monkeypatch.setattr(arkit_solve, "_fista", no_fallback)
    rng = np.random.default_rng(7)
    a = rng.normal(size=(120, 52)) * rng.uniform(0.05, 2.0, 52)
    mostly_free = rng.uniform(-0.1, 1.0, (15, 52))  # a few weights at a bound
    mostly_fixed = rng.uniform(-1.5, 0.3, (15, 52))
    b = np.vstack([mostly_free, mostly_fixed]) @ a.T
    w = BoundedLeastSquares(a).solve(b)
    ref = _scipy(a, b)
    active = ((ref <= 0) | (ref >= 1)).sum(1)
    assert ((active > 0) & (active < 26)).sum() >= 10 and (active > 26).sum() >= 10  # both kinds of frames
    assert np.abs(w - ref).max() < 1e-5


def test_solver_ridge_and_fixed_unknowns(arkit):
    a = arkit.landmark_design()
    rng = np.random.default_rng(1)
    b = rng.uniform(0, 0.8, (25, 52)) @ a.T
    fixed = np.zeros(52, bool)
    fixed[[ARKIT_INDEX["tongueOut"], ARKIT_INDEX["eyeLookInLeft"]]] = True
    w = BoundedLeastSquares(a, ridge=0.5, fixed_zero=fixed).solve(b)
    ref = _scipy(a[:, ~fixed], b, ridge=0.5)
    assert np.all(w[:, fixed] == 0)
    assert np.abs(w[:, ~fixed] - ref).max() < 1e-5


def test_solver_recovers_rig_weights_from_dense(arkit):
    rng = np.random.default_rng(2)
    truth = np.clip(rng.uniform(-0.5, 1.0, (30, 52)), 0, 1)
    truth[:, ~arkit.present] = 0
    dense = arkit.evaluate(truth).reshape(30, -1)
    w = BoundedLeastSquares(arkit.dense_design(), fixed_zero=~arkit.present).solve(dense)
    assert np.abs(w - truth).max() < 1e-3


def test_dense_solver_from_the_gram_alone_solves_the_same(arkit):
    """The dense solver keeps its normal equations, not the (N * 3, 52) float64 design (14 MB on the bundled
    face): ``ArkitRig.dense_gram`` (blocked float64 sums) equals ``D D^T``, and the solver built from it gives
    the design-built solver's weights."""
    flat = arkit.flat.astype(np.float64)
    np.testing.assert_allclose(arkit.dense_gram(), flat @ flat.T, rtol=1e-12, atol=1e-9 * np.abs(flat @ flat.T).max())
    full = BoundedLeastSquares(arkit.dense_design(), fixed_zero=~arkit.present)
    lean = BoundedLeastSquares.from_gram(arkit.dense_gram(), fixed_zero=~arkit.present)
    assert lean.design is None and np.array_equal(lean.free, full.free)
    np.testing.assert_allclose(lean.gram, full.gram, rtol=1e-12, atol=1e-9 * np.abs(full.gram).max())
    rng = np.random.default_rng(4)
    truth = np.clip(rng.uniform(-0.5, 1.0, (20, 52)), 0, 1) * arkit.present
    rhs = arkit.evaluate(truth).reshape(20, -1).astype(np.float64) @ full.design
    np.testing.assert_allclose(lean.solve_normal(rhs), full.solve_normal(rhs), atol=1e-6)
    with pytest.raises(ValueError, match="normal equations only"):
        lean.solve(np.zeros((1, full.design.shape[0])))


def test_box_qp_needs_fallback_still_kkt():
    # a near-singular Gram matrix on which the active-set iteration is capped at one step
    rng = np.random.default_rng(3)
    a = rng.normal(size=(30, 20))
    a[:, 1] = a[:, 0] + 1e-4 * rng.normal(size=30)
    g = a.T @ a
    c = rng.normal(size=(10, 20)) * 5
    w = solve_box_qp(g, c, max_iters=1)
    ref = solve_box_qp(g, c)
    obj = lambda x: 0.5 * np.einsum("ti,ij,tj->t", x, g, x) - (c * x).sum(1)  # noqa: E731
    assert np.all(obj(w) <= obj(ref) + 1e-6 * np.abs(obj(ref)).max())


def test_name_mapping_ict_to_apple(rig, arkit):
    assert arkit_source("eyeBlinkLeft") == ("eyeBlink_L",)
    assert arkit_source("browInnerUp") == ("browInnerUp_L", "browInnerUp_R")
    assert arkit_source("jawOpen") == ("jawOpen",)
    names = rig.shape_names
    assert not arkit.present[ARKIT_INDEX["tongueOut"]] and arkit.present.sum() == 51
    assert not np.any(arkit.deltas[ARKIT_INDEX["tongueOut"]])
    pair = rig.shape_deltas[names.index("browInnerUp_L")] + rig.shape_deltas[names.index("browInnerUp_R")]
    np.testing.assert_allclose(arkit.deltas[ARKIT_INDEX["browInnerUp"]], pair, atol=1e-5)
    np.testing.assert_allclose(arkit.deltas[ARKIT_INDEX["mouthSmileRight"]],
                               rig.shape_deltas[names.index("mouthSmile_R")], atol=1e-6)
    w = np.zeros(len(names))
    w[names.index("cheekPuff_L")], w[names.index("cheekPuff_R")], w[names.index("eyeBlink_R")] = 0.2, 0.6, 0.7
    aw = arkit_weights(names, w)
    assert aw[ARKIT_INDEX["cheekPuff"]] == pytest.approx(0.4) and aw[ARKIT_INDEX["eyeBlinkRight"]] == 0.7
    assert aw[ARKIT_INDEX["eyeBlinkLeft"]] == 0 and len(aw) == len(ARKIT_NAMES)


def test_compact_storage_keeps_0_01_mm_and_is_small(arkit, tmp_path):
    path = arkit.save(tmp_path / "rig.npz")
    back = ArkitRig.load(path)
    err = np.linalg.norm(back.deltas - arkit.deltas, axis=-1).max()
    assert err <= MAX_STORAGE_ERROR_MM
    assert path.stat().st_size < 0.5 * arkit.deltas.nbytes
    np.testing.assert_array_equal(back.present, arkit.present)
    np.testing.assert_array_equal(back.landmarks, arkit.landmarks)
    f16 = arkit.deltas.astype(np.float16).astype(np.float32)
    assert np.abs(arkit.deltas).max() < 32 or np.linalg.norm(f16 - arkit.deltas, axis=-1).max() > err


def test_tampered_rig_file_is_a_model_error(arkit, tmp_path):
    from facemotion_runtime.errors import ModelError

    z = dict(arkit.encode())
    z["counts"] = z["counts"] + 1
    np.savez(tmp_path / "bad.npz", **z)
    with pytest.raises(ModelError, match="do not fit"):
        ArkitRig.load(tmp_path / "bad.npz")
