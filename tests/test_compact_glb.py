"""Compact dense .glb: SVD basis within 0.05 mm of every frame, bounded-memory incremental basis, validator."""

from __future__ import annotations

import os

import numpy as np
import pytest
from facemotion_runtime import Sequence
from facemotion_runtime.compact_glb import (
    CompactGlbWriter,
    IncrementalBasis,
    estimate_compact_glb_bytes,
    write_compact_glb,
)
from facemotion_runtime.errors import InputError
from facemotion_runtime.gltf import write_glb
from facemotion_runtime.morph_glb import read_morph_glb
from test_gltf import _face, _validate


def _low_rank_sequence(frames: int = 200, rank: int = 6, n_side: int = 20, seed: int = 0) -> Sequence:
    """Frames = base + smooth curves x `rank` random fields (mm) + a 0.005 mm wobble."""
    verts, faces = _face(n_side)
    rng = np.random.default_rng(seed)
    fields = rng.normal(size=(rank,) + verts.shape) * 2.0
    t = np.linspace(0, 4 * np.pi, frames)
    curves = np.stack([np.sin((k + 1) * t / 3 + k) for k in range(rank)], 1)
    wobble = rng.normal(size=(frames,) + verts.shape) * 0.005 / np.sqrt(3)
    v = verts[None] + np.einsum("tk,knc->tnc", curves, fields) + wobble
    return Sequence(v, faces, np.arange(68) % len(verts), ["neutral"] * frames, fps=30.0, units="mm")


def _max_error_mm(path, seq: Sequence) -> float:
    frames = read_morph_glb(path).frames()
    assert len(frames) == seq.num_frames + 1
    return float(np.sqrt(((frames[:-1] * 1e3 - seq.vertices) ** 2).sum(-1)).max())


@pytest.mark.parametrize("quantize", [False, True])
def test_compact_glb_is_within_tolerance_small_and_valid(tmp_path, quantize):
    seq = _low_rank_sequence()
    path = tmp_path / "c.glb"
    with CompactGlbWriter(path, seq.faces, fps=seq.fps, quantize=quantize) as w:
        for i in range(0, seq.num_frames, 33):  # Sequence chunks, as the writer registry passes them
            w.add(Sequence(seq.vertices[i:i + 33], seq.faces, seq.landmark_indices, seq.labels[i:i + 33]))
    err = _max_error_mm(path, seq)
    assert err <= 0.05 and w.max_error_mm == pytest.approx(err, abs=1e-5)  # measured on what is stored
    assert 6 <= w.rank <= 30  # 6 fields plus the wobble, far below 200 frames
    issues = _validate(path)
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"]
    dense = write_glb(seq, tmp_path / "dense.glb")
    assert os.path.getsize(path) * 5 < os.path.getsize(dense)
    g = read_morph_glb(path)
    assert g.weights.min() >= 0.0 and g.weights.max() <= 1.0  # Blender clamps shape keys to [0, 1]
    rest_err = np.sqrt(((g.rest() * 1e3 - seq.vertices[0]) ** 2).sum(-1)).max()
    assert rest_err <= 0.05  # mesh.weights show the base (frame 0) at rest
    np.testing.assert_allclose(g.times, np.arange(201) / 30.0, atol=1e-6)
    np.testing.assert_array_equal(g.weights[-1], g.weights[-2])  # last frame held one frame period
    assert g.gltf["scenes"][0]["extras"]["rank"] == w.rank
    assert ("KHR_mesh_quantization" in g.gltf.get("extensionsRequired", [])) == quantize
    weights_acc = g.gltf["accessors"][g.gltf["animations"][0]["samplers"][0]["output"]]
    assert weights_acc["componentType"] == (5122 if quantize else 5126)  # int16 normalized when quantized


def test_tighter_tolerance_needs_more_targets(tmp_path):
    seq = _low_rank_sequence(frames=120, rank=10)
    ranks = []
    for tol in (0.5, 0.05, 0.01):
        with CompactGlbWriter(tmp_path / f"{tol}.glb", seq.faces, tolerance_mm=tol) as w:
            w.add(seq.vertices)
        assert _max_error_mm(tmp_path / f"{tol}.glb", seq) <= tol
        ranks.append(w.rank)
    assert ranks[0] < ranks[1] < ranks[2]


def test_rank_cap_reports_the_error_it_reached(tmp_path):
    seq = _low_rank_sequence(frames=80, rank=8)
    with CompactGlbWriter(tmp_path / "cap.glb", seq.faces, max_rank=3) as w:
        w.add(seq.vertices)
    assert w.rank == 3 and w.max_error_mm > 0.05
    assert w.max_error_mm == pytest.approx(_max_error_mm(tmp_path / "cap.glb", seq), rel=1e-3)


def test_incremental_basis_spans_the_batch_svd():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(700, 12)) @ rng.normal(size=(12, 90))  # rank 12, fed in uneven blocks
    basis = IncrementalBasis(90, max_rank=20, block=64)
    for i in range(0, 700, 37):
        basis.add(a[i:i + 37])
    v = basis.basis()
    assert v.shape == (12, 90)
    np.testing.assert_allclose(v @ v.T, np.eye(12), atol=1e-9)
    np.testing.assert_allclose(a - (a @ v.T) @ v, 0.0, atol=1e-8)  # the batch row space is spanned
    s_batch = np.linalg.svd(a, compute_uv=False)[:12]
    np.testing.assert_allclose(np.sqrt(basis.s2), s_batch, rtol=1e-9)


def test_per_frame_layout_is_todays_writer(tmp_path):
    seq = _low_rank_sequence(frames=12)
    write_compact_glb(seq, tmp_path / "pf.glb", layout="per_frame")
    write_glb(seq, tmp_path / "today.glb")
    assert (tmp_path / "pf.glb").read_bytes() == (tmp_path / "today.glb").read_bytes()


def test_still_sequence_and_given_base(tmp_path):
    seq = _low_rank_sequence(frames=5)
    still = Sequence(np.repeat(seq.vertices[:1], 5, 0), seq.faces, seq.landmark_indices, fps=30.0)
    write_compact_glb(still, tmp_path / "still.glb")
    assert _max_error_mm(tmp_path / "still.glb", still) < 1e-4
    neutral = seq.vertices[0] - np.array([0, 0, 1.0], np.float32)
    write_compact_glb(seq, tmp_path / "n.glb", base=neutral)
    np.testing.assert_allclose(read_morph_glb(tmp_path / "n.glb").rest(), neutral * 1e-3, atol=1e-6)
    assert _max_error_mm(tmp_path / "n.glb", seq) <= 0.05


def test_failure_leaves_nothing_and_size_estimate_bounds_the_file(tmp_path):
    seq = _low_rank_sequence(frames=40)
    with pytest.raises(InputError, match="NaN"), CompactGlbWriter(tmp_path / "x.glb", seq.faces) as w:
        w.add(seq.vertices[:20])
        w.add(np.full((1, seq.num_vertices, 3), np.nan))
    assert os.listdir(tmp_path) == []  # neither the file nor the spool
    path = write_compact_glb(seq, tmp_path / "e.glb")
    worst = estimate_compact_glb_bytes(seq.num_vertices, len(seq.faces), 40)
    assert os.path.getsize(path) <= worst + 200 * 40 + 2000  # + the JSON of up to 40 targets
    assert worst == estimate_compact_glb_bytes(seq.num_vertices, len(seq.faces), 40, rank=40)


def test_dropped_writers_leave_no_temporary_files(tmp_path):
    import gc

    from facemotion_runtime.arkit_files import ArkitCsvWriter

    seq = _low_rank_sequence(frames=4)
    w = CompactGlbWriter(tmp_path / "c.glb", seq.faces)
    w.add(seq.vertices)
    c = ArkitCsvWriter(tmp_path / "a.csv")
    c.add(np.zeros((2, 52)))
    assert len(os.listdir(tmp_path)) == 2  # the spool and the CSV's temporary sibling
    del w, c
    gc.collect()
    assert os.listdir(tmp_path) == []


def test_streaming_writer_memory_is_bounded_by_its_buffers_not_the_frames(tmp_path):
    """The writer's traced allocations (tracemalloc: numpy reports its buffers) while 1,200 frames of a
    10,800-float face stream in and the file is written stay within a few 64-frame blocks; the writer
    before issue 13 peaked at ~1,300 frames' worth (256-frame float64 blocks and their copies)."""
    import tracemalloc

    seq = _low_rank_sequence(frames=1200, rank=6, n_side=60)
    v = seq.vertices.astype(np.float32)
    frame = v[0].nbytes
    tracemalloc.start()
    try:
        w = CompactGlbWriter(tmp_path / "stream.glb", seq.faces, quantize=True, max_rank=32)
        for i in range(0, len(v), 64):
            w.add(v[i:i + 64])
        adding = tracemalloc.get_traced_memory()[1]
        tracemalloc.reset_peak()
        w.close()
        closing = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert w.rank == 6 and w.max_error_mm <= 0.05
    assert adding < 512 * frame, f"adding frames peaked at {adding / frame:.0f} frames' worth"
    assert closing < 512 * frame, f"writing the file peaked at {closing / frame:.0f} frames' worth"
    assert _max_error_mm(tmp_path / "stream.glb", seq) <= 0.05


def test_incremental_basis_buffers_grow_with_the_rank_not_the_rows():
    rng = np.random.default_rng(2)
    dim, rank = 300, 12
    a = (rng.normal(size=(2000, rank)) @ rng.normal(size=(rank, dim))).astype(np.float32)
    basis = IncrementalBasis(dim, max_rank=64, dtype=np.float32)
    for i in range(0, len(a), 50):
        basis.add(a[i:i + 50])
        # the retained rows (float32 like the input, exactly the rank so far) and one pending block of 64 rows
        assert basis.nbytes <= rank * dim * 4 + 64 * dim * 4
    v = basis.basis()
    assert v.shape == (rank, dim)
    np.testing.assert_allclose(a - (a @ v.T) @ v, 0.0, atol=1e-3)


def test_float32_basis_rows_keep_the_rank_and_the_singular_values():
    """The writer's basis keeps float32 rows (half the memory of float64) and folds with the Gram of the rows
    as stored: a rank-12 float32 matrix stays rank 12 (with diag(s2) for the rounded rows, the mismatch
    made up to 64 spurious components of ~5e-5 of the top singular value) and the singular values are the
    float64 basis's."""
    rng = np.random.default_rng(2)
    a = (rng.normal(size=(2000, 12)) @ rng.normal(size=(12, 300))).astype(np.float32)
    b32 = IncrementalBasis(300, max_rank=64, dtype=np.float32)
    b64 = IncrementalBasis(300, max_rank=64)
    for i in range(0, len(a), 50):
        b32.add(a[i:i + 50])
        b64.add(a[i:i + 50])
    v, v64 = b32.basis(), b64.basis()
    assert v.shape == (12, 300) and b32.rows.dtype == np.float32
    np.testing.assert_allclose(np.sqrt(b32.s2), np.sqrt(b64.s2), rtol=1e-6)
    np.testing.assert_allclose(np.abs(v @ v64.T), np.eye(12), atol=1e-5)  # the same directions


def test_rows_buffer_is_not_copied_when_the_rank_grows():
    rng = np.random.default_rng(5)
    basis = IncrementalBasis(200, max_rank=40, dtype=np.float32)
    basis.add(rng.normal(size=(64, 5)) @ rng.normal(size=(5, 200)))
    store = basis._store
    for rank in (15, 30):  # the rank grows fold by fold
        basis.add(rng.normal(size=(64, rank)) @ rng.normal(size=(rank, 200)))
        assert basis._store is store and basis.rows.base is store
    assert basis.nbytes == (len(basis.rows) + basis._fold_rows) * 200 * 4


def test_quantized_write_needs_no_float_targets(tmp_path):
    from facemotion_runtime.morph_glb import quantize_morph, write_morph_glb

    seq = _low_rank_sequence(frames=10)
    base = seq.vertices[0].astype(np.float64) * 1e-3
    targets = (seq.vertices[1:4] - seq.vertices[0]).astype(np.float32) * 1e-3
    weights = np.random.default_rng(0).uniform(0, 1, (10, 3)).astype(np.float32)
    qm = quantize_morph(base, targets, weights)
    args = dict(base=base, faces=seq.faces, weights=weights, fps=30.0, target_names=["a", "b", "c"], quantize=True,
                quantized=qm)
    write_morph_glb(tmp_path / "with.glb", targets=targets, **args)
    write_morph_glb(tmp_path / "without.glb", targets=None, **args)
    assert (tmp_path / "with.glb").read_bytes() == (tmp_path / "without.glb").read_bytes()
    with pytest.raises(InputError, match="targets are needed"):
        write_morph_glb(tmp_path / "x.glb", targets=None, **(args | {"quantized": None}))
