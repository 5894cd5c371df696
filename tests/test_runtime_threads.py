"""Threads that help: ``threads=N`` = N concurrent single-threaded decoder runs, the generator on the caller's
thread, no spinning pools; output bit-identical whatever the thread count."""

from __future__ import annotations

import threading
import time

import numpy as np
from _standins import cached_models
from facemotion_runtime import FaceMotion
from facemotion_runtime.threads import default_threads


def _intra(model) -> int:
    return model.session.get_session_options().intra_op_num_threads


def test_threads_set_concurrent_decoder_runs_not_intra_op_pools(tmp_path_factory):
    models = cached_models(tmp_path_factory)
    fm = FaceMotion.load(models, threads=3)
    assert fm.bundle.threads == 3 and fm.bundle.decoder.workers == 3
    assert _intra(fm.bundle.generator) == 1 and _intra(fm.bundle.decoder) == 1
    assert FaceMotion.load(models).bundle.decoder.workers == default_threads()


def test_output_is_bit_identical_for_any_thread_count(tmp_path_factory):
    models = cached_models(tmp_path_factory)
    labels = ["neutral", "high_smile", "mouth_open", "neutral"]
    ref = FaceMotion.load(models, threads=1).generate(labels, seed=5).vertices
    for t in (2, 3, 7):
        fm = FaceMotion.load(models, threads=t)
        assert np.array_equal(fm.generate(labels, seed=5).vertices, ref), t
        chunks = np.concatenate([c.vertices for c in fm.generate_chunks(labels, seed=5, chunk=10)])
        assert np.array_equal(chunks, ref), t


def test_decoder_chunks_really_run_concurrently(tmp_path_factory):
    fm = FaceMotion.load(cached_models(tmp_path_factory), threads=3)
    dec = fm.bundle.decoder
    run, lock = dec.run, threading.Lock()
    state = {"now": 0, "most": 0, "rows": 0}

    def slow_run(outputs, feeds):
        with lock:
            state["now"] += 1
            state["most"] = max(state["most"], state["now"])
        time.sleep(0.02)  # long enough for the other workers to start theirs
        try:
            out = run(outputs, feeds)
        finally:
            with lock:
                state["now"] -= 1
                state["rows"] += len(feeds["landmark_displacement"])
        return out

    dec.run = slow_run
    d = np.random.default_rng(0).normal(size=(30, len(fm.landmark_indices), 3))
    out = fm.decode(d, chunk=4)  # 8 chunks on 3 workers
    dec.run = run
    assert state["most"] == 3 and state["rows"] == 30
    assert np.array_equal(out, fm.decode(d, chunk=4))


def test_more_threads_do_not_burn_cpu(tmp_path_factory):
    """Spinning intra-op workers (the generator's after its one short run) used to triple the CPU time of a
    transition with 2 threads; concurrent single-threaded runs only use the CPU they compute with."""
    models = cached_models(tmp_path_factory)
    labels = ["neutral", "high_smile", "neutral"]
    cpu = {}
    for t in (1, 2):
        fm = FaceMotion.load(models, threads=t)
        fm.decode_chunk = 1  # many short decoder runs, each followed by spinning in the old pools
        fm.generate(labels, seed=0)
        times = []
        for _ in range(5):
            c0 = time.process_time()
            fm.generate(labels, seed=0)
            times.append(time.process_time() - c0)
        cpu[t] = float(np.median(times))
    # the old per-session pools measured 2.4-3x; a loaded machine adds thread wake-ups to the new path (1.7x seen)
    assert cpu[2] < 2.0 * cpu[1], cpu


def _kinds(tmp_path_factory):
    import shutil

    from _standins import add_arkit_kinds

    src = cached_models(tmp_path_factory)
    return add_arkit_kinds(shutil.copytree(src, tmp_path_factory.mktemp("kinds-threads") / "models"))


def test_rig_kinds_follow_threads_and_are_bit_identical(tmp_path_factory):
    """The linear and rig kinds evaluate the shapes on ``threads`` concurrent single-threaded onnxruntime
    runs (numpy's BLAS pool would use every core whatever ``threads`` says)."""
    models = _kinds(tmp_path_factory)
    labels = ["neutral", "high_smile", "mouth_open", "neutral"]
    for kind in ("linear", "rig"):
        ref = FaceMotion.load(models, threads=1, decoder=kind).generate(labels, seed=3)
        for t in (2, 3):
            fm = FaceMotion.load(models, threads=t, decoder=kind)
            assert fm.decoder.matmul.workers == t and _intra(fm.decoder.matmul.model) == 1
            seq = fm.generate(labels, seed=3)
            assert np.array_equal(seq.vertices, ref.vertices), (kind, t)
            assert np.array_equal(seq.blendshapes, ref.blendshapes), (kind, t)


def test_one_thread_means_one_cpu_for_the_rig_kinds(tmp_path_factory):
    """``threads=1``: the process's CPU time stays at its wall time while the linear kind decodes (numpy's
    matmul here ran on every core of a quiet machine, CPU ~2x wall on 2 cores)."""
    fm = FaceMotion.load(_kinds(tmp_path_factory), threads=1, decoder="linear")
    d = np.random.default_rng(0).normal(0, 2, (256, len(fm.landmark_indices), 3))
    fm.decode(d)
    c0, t0 = time.process_time(), time.perf_counter()
    for _ in range(10):
        fm.decode(d)
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    assert cpu <= 1.2 * wall + 0.01, (cpu, wall)


def _occupy(model, seconds: float) -> threading.Event:
    """Hold the model's one pool worker (a worker whose core is parked) until the returned event is set."""
    release = threading.Event()
    model._executor().submit(release.wait, seconds)
    return release


def test_a_late_worker_does_not_hold_the_caller_up(tmp_path_factory):
    # s2d kind: the caller runs every chunk itself and does not wait for a helper that never started
    models = cached_models(tmp_path_factory)
    labels = ["neutral", "high_smile", "neutral"]
    ref = FaceMotion.load(models, threads=1).generate(labels, seed=3).vertices
    fm = FaceMotion.load(models, threads=2)
    fm.generate(labels, seed=3)
    release = _occupy(fm.bundle.decoder, 5.0)
    try:
        t0 = time.perf_counter()
        out = fm.generate(labels, seed=3).vertices
        waited = time.perf_counter() - t0
    finally:
        release.set()
    assert waited < 2.0, f"generate waited {waited:.2f} s for a busy worker"
    assert np.array_equal(out, ref)


def test_a_late_worker_does_not_hold_the_linear_solve_up():
    # the bundled default (linear kind): the weights' solve queued behind a busy worker is solved by the caller
    ref = FaceMotion.load(threads=1).generate(["neutral", "mouth_open"], seed=2)
    fm = FaceMotion.load(threads=2)
    assert fm.decoder.kind == "linear"
    fm.generate(["neutral", "mouth_open"], seed=2)
    product = fm.decoder.fused or fm.decoder.matmul
    release = _occupy(product.model, 5.0)
    try:
        t0 = time.perf_counter()
        seq = fm.generate(["neutral", "mouth_open"], seed=2)
        waited = time.perf_counter() - t0
    finally:
        release.set()
    assert waited < 2.0, f"generate waited {waited:.2f} s for a busy worker"
    assert np.array_equal(seq.vertices, ref.vertices) and np.array_equal(seq.blendshapes, ref.blendshapes)


def test_the_s2d_kind_keeps_its_products_on_threads():
    """The s2d kind's landmark spread and its weights' right-hand side run on onnxruntime (``threads``
    single-threaded runs), as numpy computes them, and ``threads=1`` stays on one CPU (numpy's BLAS used
    every core there: CPU 1.6x the wall time on 2 cores)."""
    from pathlib import Path

    models = Path(__file__).resolve().parents[1] / "models"
    fm = FaceMotion.load(models, threads=1, decoder="s2d")
    dec = fm.decoder
    d = np.random.default_rng(0).normal(0, 2, (12, len(fm.landmark_indices), 3)).astype(np.float32)
    dense = fm.decode(d)
    weights = dec.weights_from_dense(dense)  # its first call also forms the rig's Gram matrix, on numpy
    assert dec.landmark_fit.product is not None and dec._projection is not None
    time.sleep(0.5)  # numpy's BLAS workers spin a while after a product: not this decode's CPU time
    c0, t0 = time.process_time(), time.perf_counter()
    for _ in range(5):
        dec.weights_from_dense(fm.decode(d))
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    assert cpu <= 1.2 * wall + 0.01, (cpu, wall)
    product, dec.landmark_fit.product = dec.landmark_fit.product, None  # numpy's products, for reference
    np.testing.assert_allclose(fm.decode(d), dense, atol=1e-4)
    dec.landmark_fit.product = product
    rhs = dense.reshape(len(dense), -1) @ dec.rig.flat[dec.dense_solver().free].T
    np.testing.assert_allclose(weights, dec.dense_solver().solve_normal(rhs.astype(np.float64)), atol=1e-4)
