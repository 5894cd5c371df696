"""The linear kind's decode with its landmark fit (``c D' + W x + base``) as one onnxruntime run per block of
vertices (issue 13 goal 1): valid hand-written ONNX, the numbers of a float64 reference, bit-identical for
every worker count; and the bundled default decoding through it on ``threads`` workers."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from facemotion_runtime.linear_fit_model import LinearFitModel, linear_fit_model_bytes


def test_hand_written_model_is_valid_onnx():
    onnx = pytest.importorskip("onnx")
    model = onnx.load_from_string(linear_fit_model_bytes(52, 68))
    onnx.checker.check_model(model, full_check=True)
    assert [n.op_type for n in model.graph.node] == ["Gemm", "MatMul", "Transpose", "Reshape", "Add"]
    assert [i.name for i in model.graph.input] == ["c", "x", "shapes", "spread", "offset"]
    assert [list(onnx.numpy_helper.to_array(t)) for t in model.graph.initializer] == [[0, -1]]
    perm = [a for n in model.graph.node for a in n.attribute if a.name == "perm"]
    assert [list(a.ints) for a in perm] == [[0, 2, 1]]


def _problem(frames: int, n: int = 2500, k: int = 68, s: int = 52, seed: int = 0):
    rng = np.random.default_rng(seed)
    shapes = rng.normal(size=(s, 3 * n)).astype(np.float32)
    spread = rng.uniform(0, 1, (n, k)).astype(np.float32)
    c = rng.normal(size=(frames, s)).astype(np.float32)
    x = rng.normal(size=(frames, k, 3)).astype(np.float32)
    base = rng.normal(size=(n, 3)).astype(np.float32) * 50
    return shapes, spread, c, x, base


@pytest.mark.parametrize("frames", [1, 7, 30, 64])
def test_blocks_compute_the_reference_and_do_not_depend_on_the_workers(frames):
    shapes, spread, c, x, base = _problem(frames)
    ref64 = (c.astype(np.float64) @ shapes + np.einsum("vk,tkc->tvc", spread.astype(np.float64), x).reshape(frames, -1)
             + base.reshape(-1))
    model = LinearFitModel(shapes, spread, workers=1, block=1000)  # 3 blocks, the last one short
    assert len(model.vertices) == 3
    out = model(c, x, base.reshape(-1))
    assert out.shape == (frames, 3 * 2500) and out.dtype == np.float32
    np.testing.assert_allclose(out, ref64, rtol=1e-5, atol=2e-3)  # float32 rounding of sums of ~120 terms
    np.testing.assert_allclose(model(c, x), ref64 - base.reshape(-1), rtol=1e-5, atol=2e-3)
    for workers in (2, 3, 8):
        assert np.array_equal(LinearFitModel(shapes, spread, workers=workers, block=1000)(c, x, base.reshape(-1)),
                              out), workers


@pytest.mark.parametrize(("bad", "found"), [(np.nan, "NaN or inf"), (1e12, "a coordinate of")])
@pytest.mark.parametrize("workers", [1, 3])
def test_a_block_beyond_the_bound_is_named_by_its_worker(bad, found, workers):
    """``check``: each block's worker checks what it computed (finite, within the coordinate bound), so the
    frames need no scan afterwards; a bad block anywhere is one ModelError naming the source."""
    from facemotion_runtime.errors import ModelError

    shapes, spread, c, x, base = _problem(4)
    model = LinearFitModel(shapes, spread, workers=workers, block=1000)
    good = model(c, x, base.reshape(-1), check="the linear decoder")
    assert np.array_equal(good, model(c, x, base.reshape(-1)))  # checking changes nothing
    shapes[:, 3 * 2200] = bad  # one vertex of the last block
    with pytest.raises(ModelError, match=f"the linear decoder produced {found}"):
        LinearFitModel(shapes, spread, workers=workers, block=1000)(c, x, base.reshape(-1), check="the linear decoder")
    LinearFitModel(shapes, spread, workers=workers, block=1000)(c, x, base.reshape(-1))  # unchecked: no error


def test_no_frames_and_mismatched_shapes():
    shapes, spread, c, x, _ = _problem(3, n=50)
    model = LinearFitModel(shapes, spread)
    assert model(c[:0], x[:0]).shape == (0, 150)
    with pytest.raises(ValueError, match="shapes must be"):
        LinearFitModel(shapes[:, :-3], spread)


@pytest.fixture(scope="module")
def bundled():
    from facemotion_runtime import FaceMotion

    fm = FaceMotion.load(threads=1)
    if fm.decoder.kind != "linear" or fm.decoder.landmark_fit is None:
        pytest.skip("the bundled default is not the linear kind with a landmark fit")
    return fm


def test_bundled_linear_kind_decodes_through_the_blocks_bit_identically(bundled):
    """The bundled default: the same frames and weights for every thread count, the frames within float32
    rounding of numpy's ``landmark_fit.apply(rig.evaluate(c))`` (the path before), the weights equal."""
    from facemotion_runtime import FaceMotion

    labels = ["neutral", "mouth_open", "high_smile"]
    ref = bundled.generate(labels, seed=4)
    assert bundled.decoder.fused is not None and bundled.decoder.fused.workers == 1
    for t in (2, 3):
        seq = FaceMotion.load(threads=t).generate(labels, seed=4)
        assert np.array_equal(seq.vertices, ref.vertices), t
        assert np.array_equal(seq.blendshapes, ref.blendshapes), t
    fm = FaceMotion.load(threads=2)
    fm.decoder.fused = None  # numpy: the dense product, then the landmark fit's spread of the residual
    old = fm.generate(labels, seed=4)
    assert np.abs(old.vertices - ref.vertices).max() < 1e-4  # mm
    np.testing.assert_allclose(old.blendshapes, ref.blendshapes, atol=1e-6)


def test_weights_solve_runs_beside_the_blocks_and_its_worker_joins_them(bundled):
    """threads=2: the solve is submitted first to the pool's one worker, the caller starts on the blocks,
    the worker takes the blocks left once the solve is done -- both threads run blocks."""
    from facemotion_runtime import FaceMotion

    fm = FaceMotion.load(threads=2)
    fm.generate(["neutral", "mouth_open"], seed=0)  # the first solve also builds its cached normal equations
    model = fm.decoder.fused.model
    run, lock, seen = model.run, threading.Lock(), {"blocks": set(), "solve": set()}

    def slow_run(outputs, feeds):
        with lock:
            seen["blocks"].add(threading.get_ident())
        time.sleep(0.01)  # blocks longer than the solve, so the worker is back for some of them
        return run(outputs, feeds)

    solve = fm.decoder._weights_of

    def traced_solve(*args):
        with lock:
            seen["solve"].add(threading.get_ident())
        return solve(*args)

    model.run, fm.decoder._weights_of = slow_run, traced_solve
    seq = fm.generate(["neutral", "mouth_open"], seed=0)
    assert len(seen["blocks"]) == 2 and seen["solve"] and threading.get_ident() not in seen["solve"]
    assert seen["solve"] <= seen["blocks"]
    assert np.array_equal(seq.vertices, bundled.generate(["neutral", "mouth_open"], seed=0).vertices)
