"""What ``import`` and ``FaceMotion.load`` pull in (cold start), and that the decode chunk changes runs, not results."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from _standins import cached_models
from conftest import REPO


def test_import_and_load_stay_light(tmp_path_factory):
    models = cached_models(tmp_path_factory)
    code = ("import sys, json, facemotion_runtime as f\n"
            "a = sorted(m for m in ('trimesh', 'onnxruntime', 'scipy') if m in sys.modules)\n"
            f"fm = f.FaceMotion.load({str(models)!r})\n"
            "b = sorted(m for m in ('trimesh', 'onnxruntime', 'scipy') if m in sys.modules)\n"
            "print(json.dumps([a, b, len(fm.face.vertices)]))\n")
    env = {"PYTHONPATH": f"{REPO}:{REPO / 'runtime'}", "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    after_import, after_load, n = json.loads(out.stdout.strip().splitlines()[-1])
    assert after_import == [] and after_load == [] and n > 0


def test_decode_chunk_changes_runs_not_results(tmp_path_factory):
    """Frames per decoder run only split the work: the vertices are identical for any chunk size and any
    thread count, and each run is the one ``balanced_runs`` plans (a chunk that is a multiple of 8 gets runs
    padded to a multiple of 8 frames)."""
    from facemotion_runtime import FaceMotion
    from facemotion_runtime.session import balanced_runs

    results = {}
    for threads in (1, 2):
        fm = FaceMotion.load(cached_models(tmp_path_factory), threads=threads)
        calls = []
        run = fm.bundle.decoder.run
        fm.bundle.decoder.run = (lambda out, feeds, calls=calls, run=run:
                                 calls.append(len(feeds["landmark_displacement"])) or run(out, feeds))
        for chunk in (1, 4, 7, 16, 32, 64):
            calls.clear()
            fm.decode_chunk = chunk
            results[threads, chunk] = fm.generate(["neutral", "high_smile", "neutral"], seed=3)  # 59 frames
            assert sorted(calls) == sorted(size for _, _, size in balanced_runs(59, chunk, threads))
            assert max(calls) <= max(chunk, 8) and sum(calls) >= 59
    ref = results[1, 1]
    for key, seq in results.items():
        np.testing.assert_array_equal(seq.vertices, ref.vertices, err_msg=f"threads, decode_chunk {key}")
        assert seq.labels == ref.labels


@pytest.mark.parametrize("workers", [1, 2, 3, 16])
def test_balanced_runs_cover_the_rows_once(workers):
    from facemotion_runtime.session import RUN_ALIGN, balanced_runs

    for count in range(0, 140):
        for chunk in (1, 4, 7, 16, 32):
            runs = balanced_runs(count, chunk, workers)
            covered = np.concatenate([np.arange(a, b) for a, b, _ in runs]) if runs else np.zeros(0, int)
            assert np.array_equal(covered, np.arange(count)), (count, chunk)
            assert all(b - a <= chunk and size >= b - a for a, b, size in runs)
            if chunk % RUN_ALIGN == 0 and count >= RUN_ALIGN // 2:
                assert all(size % RUN_ALIGN == 0 and size <= chunk for _, _, size in runs)
            else:
                assert all(size == b - a for a, b, size in runs)
    assert balanced_runs(30, 32, 1) == [(0, 30, 32)]  # one aligned run on one thread
    assert balanced_runs(30, 32, 2) == [(0, 16, 16), (16, 30, 16)]  # one per thread
    assert [size for _, _, size in balanced_runs(30, 32, 16)] == [8, 8, 8, 8]  # none under 8 frames
    assert [size for _, _, size in balanced_runs(64, 32, 1)] == [32, 32]  # none over the chunk


def test_a_dropped_chunk_is_freed_before_the_next_is_decoded(tmp_path_factory):
    """Streaming memory is one chunk: neither ``generate_chunks`` nor ``write_chunks`` holds the previous
    chunk while the next one is decoded (both did: two chunks, 17 MB at 64 frames of the bundled face)."""
    import weakref

    from facemotion_runtime import FaceMotion
    from facemotion_runtime.writers import write_chunks

    fm = FaceMotion.load(cached_models(tmp_path_factory), threads=1)
    previous, alive = [], []
    decode = fm.decoder.decode_onto

    def traced(*args, **kwargs):
        alive.append(any(ref() is not None for ref in previous))
        frames, weights = decode(*args, **kwargs)
        previous.append(weakref.ref(frames))
        return frames, weights

    fm.decoder.decode_onto = traced
    labels = ["neutral", "high_smile", "neutral"]
    for chunk in fm.generate_chunks(labels, seed=0, chunk=10):
        assert chunk.num_frames <= 10
        del chunk
    assert len(alive) == 6 and not any(alive)
    previous.clear(), alive.clear()
    total = 2 * 29 + 1
    info = fm._info(fm.face, 30.0, total)
    write_chunks(fm.generate_chunks(labels, seed=0, chunk=10), [(tmp_path_factory.mktemp("w") / "o.npz", None)],
                 info=info)
    assert len(alive) == 6 and not any(alive)
