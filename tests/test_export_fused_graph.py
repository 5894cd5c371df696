"""The fused decoder graph (export.fused_graph): the same function as S2D-Dec (<= 1e-4 mm against the reference
graph) with the first Linear, every up-sampling and every bias folded into the spiral convolutions, on the
shipped architecture over the procedural face (5,094 vertices, untrained, so it builds and runs in seconds);
and that it is what the export writes."""

from __future__ import annotations

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from facemotion_runtime.mesh_io import faces_hash
from onnx import numpy_helper

from benchmarks.flops import decoder_flops_per_frame
from export.export_decoder import PARITY_MM, check_parity, export_decoder, export_decoder_checkpoint, main
from export.fused_graph import (
    BLOCK,
    DECODE_CHUNK,
    flops_per_frame,
    fuse,
    fused_model,
    reference_forward,
)
from export.onnx_export import FORBIDDEN_OPS
from training.data.procedural.face_rig import make_rig
from training.s2d.checkpoint import hierarchy_to_tensors, save_checkpoint
from training.s2d.decoder import S2DDecoder
from training.s2d.hierarchy import build_hierarchy

CHANNELS = (128, 64, 32, 32, 16)  # the shipped architecture (its FLOP ratio is the one claimed)


@pytest.fixture(scope="module")
def face():
    rig = make_rig()
    return rig.neutral, rig.faces, np.asarray(rig.landmarks, np.int64)


@pytest.fixture(scope="module")
def hierarchy(face):
    return build_hierarchy(face[0], face[1], cache=False)


@pytest.fixture(scope="module")
def decoder(hierarchy):
    torch.manual_seed(0)
    dec = S2DDecoder(hierarchy, channels=CHANNELS, in_scale=2.0, out_scale=3.0).eval()
    with torch.no_grad():  # trained-like: non-zero biases everywhere
        for p in dec.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return dec


def _x(batch: int, seed: int = 0) -> torch.Tensor:
    return torch.randn(batch, 68, 3, generator=torch.Generator().manual_seed(seed)) * 3.0


def _run(model: onnx.ModelProto, x: np.ndarray) -> np.ndarray:
    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    sess = ort.InferenceSession(model.SerializeToString(), opts, providers=["CPUExecutionProvider"])
    return sess.run(None, {"landmark_displacement": x})[0]


def test_folded_maths_is_the_decoder(decoder):
    x = _x(3)
    with torch.no_grad():
        ref = decoder(x).double().numpy()
    out = reference_forward(fuse(decoder), x.numpy())
    assert out.shape == ref.shape == (3, 5094, 3)
    assert np.abs(out - ref).max() <= 1e-4 and np.abs(ref).max() > 1.0  # not a trivially small output


def test_folded_levels_are_the_up_sampled_spirals(decoder):
    f = fuse(decoder)
    s = decoder.convs[1].length
    assert [lv.num_fine for lv in f.levels] == decoder.sizes[-2::-1]
    for lv in f.levels:
        nnz = np.count_nonzero(lv.values, axis=1)
        assert nnz.max() <= 3 * s and 18 <= nnz.mean() <= 24  # ~21-22 merged terms per fine vertex
        # every up-sampling row sums to 1, so a fine vertex's terms sum to the spiral length
        np.testing.assert_allclose(lv.values.sum(1), s, atol=1e-5)
        assert lv.rows.min() >= 0 and lv.rows.max() < s * lv.num_coarse


@pytest.fixture(scope="module")
def reference_onnx(decoder, face, tmp_path_factory):
    """The reference graph: the S2DDecoder module exported as is."""
    return export_decoder(decoder, tmp_path_factory.mktemp("ref") / "ref.onnx", num_vertices=5094,
                          topology_hash=faces_hash(face[1], 5094), landmarks=face[2])


@pytest.mark.parametrize(("block", "layout"), [(BLOCK, "vcb"), (2000, "vcb"), (10**9, "vcb"), (BLOCK, "vbc")])
def test_fused_graph_matches_the_reference_graph(decoder, reference_onnx, block, layout):
    model = fused_model(fuse(decoder), block=block, layout=layout)
    gathers = sum(n.op_type == "Gather" for n in model.graph.node)
    one_per_level = len(fuse(decoder).levels) + 1  # + the output's return to mesh order (and, in the (V, B, C)
    # layout, to (B, V, 3)), one Gather
    assert gathers > one_per_level if block < 10**9 else gathers == one_per_level
    assert not {n.op_type for n in model.graph.node} & FORBIDDEN_OPS
    worst = 0.0
    for batch in (1, 4, 7, 16):  # dynamic batch
        x = _x(batch, seed=batch).numpy()
        ref = _run(onnx.load(str(reference_onnx)), x)
        assert ref.shape == (batch, 5094, 3) and np.abs(ref).max() > 1.0
        worst = max(worst, float(np.abs(_run(model, x) - ref).max()))
    assert worst <= PARITY_MM


@pytest.mark.parametrize("layout", ["vcb", "vbc"])
def test_biases_ride_on_a_constant_channel(decoder, layout):
    """No bias Add in the graph (the ``(V, B, C)`` layout's one Add builds the output's row indices), and every
    hidden level's last channel, as onnxruntime computes it, is 1."""
    f = fuse(decoder)
    model = fused_model(f, layout=layout)
    adds = [n.output[0] for n in model.graph.node if n.op_type == "Add"]
    assert adds == ([] if layout == "vcb" else ["out_rows"])
    hidden = [f"h{i}" for i, lv in enumerate(f.levels, start=1) if lv.activation]
    model.graph.output.extend(onnx.ValueInfoProto(name=h) for h in hidden)
    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    outs = sess.run(hidden, {"landmark_displacement": _x(5).numpy()})
    for h, lv in zip(outs, f.levels):
        c = lv.weight.shape[2]
        rows = h.reshape(lv.num_fine, c, 5) if layout == "vcb" else h.reshape(lv.num_fine, 5, c).transpose(0, 2, 1)
        np.testing.assert_allclose(rows[:, -1], 1.0, atol=1e-5)
        assert np.abs(rows[:, :-1]).max() > 0.1  # the real channels are not constant


def test_fuse_refuses_up_sampling_rows_that_do_not_sum_to_one(hierarchy):
    torch.manual_seed(1)
    dec = S2DDecoder(hierarchy, channels=CHANNELS).eval()
    dec.ups[-1].up_w = dec.ups[-1].up_w * 0.9  # a new buffer: the shared hierarchy stays as it is
    with pytest.raises(ValueError, match="sum to 1"):
        fuse(dec)


def test_fused_graph_has_a_third_of_the_flops_and_few_kernels(decoder, reference_onnx, tmp_path):
    fused_path = tmp_path / "fused.onnx"
    f = fuse(decoder)
    onnx.save_model(fused_model(f, block=10**9), str(fused_path))
    counted, ref = decoder_flops_per_frame(fused_path), decoder_flops_per_frame(reference_onnx)
    assert counted["matmul"] == flops_per_frame(f, block=10**9)["matmul"]
    assert counted["total"] < 0.45 * ref["total"]
    assert len(onnx.load(str(fused_path)).graph.node) < 0.4 * len(onnx.load(str(reference_onnx)).graph.node)
    blocked = flops_per_frame(f)["matmul"]  # the shipped blocks pad less than one block per level
    assert blocked <= counted["matmul"]


def test_export_checkpoint_as_fused_graph(decoder, hierarchy, face, tmp_path):
    v, f, lm = face
    ckpt = save_checkpoint(tmp_path / "best.pt", {
        "config": decoder.config(), "hierarchy": hierarchy_to_tensors(hierarchy), "state_dict": decoder.state_dict(),
        "faces": torch.from_numpy(f), "neutral": torch.from_numpy(v), "landmarks": torch.from_numpy(lm),
        "num_vertices": len(v), "topology_hash": faces_hash(f, len(v))})
    out = export_decoder_checkpoint(ckpt, tmp_path / "decoder.onnx")  # the default graph
    written = onnx.load(str(out))
    meta = {p.key: p.value for p in written.metadata_props}
    assert meta["kind"] == '"decoder"' and meta["num_vertices"] == "5094"
    assert written.producer_name == "facemotion.export.fused_graph"
    expected = fused_model(fuse(decoder), num_landmarks=68)  # node for node, weight for weight
    assert [(n.op_type, list(n.input)) for n in written.graph.node] == \
        [(n.op_type, list(n.input)) for n in expected.graph.node]
    got = {t.name: numpy_helper.to_array(t) for t in written.graph.initializer}
    for t in expected.graph.initializer:
        np.testing.assert_array_equal(got[t.name], numpy_helper.to_array(t))
    assert check_parity(decoder, out, 68) <= PARITY_MM
    cli = tmp_path / "cli.onnx"
    main([str(ckpt), str(cli)])  # python -m export.export_decoder CHECKPOINT OUT
    assert onnx.load(str(cli)).producer_name == "facemotion.export.fused_graph"
    with pytest.raises(ValueError, match="unknown decoder graph"):
        export_decoder_checkpoint(ckpt, tmp_path / "x.onnx", graph="sparse")


def test_fused_export_declares_the_run_size_the_runtime_uses(decoder, face, tmp_path):
    from types import SimpleNamespace

    from facemotion_runtime.api import DECODE_CHUNK as FALLBACK
    from facemotion_runtime.api import decode_chunk_of

    from export.export_decoder import export_fused_decoder

    path = export_fused_decoder(decoder, tmp_path / "d.onnx", num_vertices=5094,
                                topology_hash=faces_hash(face[1], 5094), landmarks=face[2])
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert meta["decode_chunk"] == str(DECODE_CHUNK) != str(FALLBACK)

    def bundle(m):
        return SimpleNamespace(manifest={"files": {"decoder.onnx": {"metadata": m}}})

    assert decode_chunk_of(bundle(meta)) == DECODE_CHUNK
    assert decode_chunk_of(bundle({})) == FALLBACK  # decoders exported before: the runtime's own run size


def test_fused_graph_computes_z_per_coarse_vertex_with_frames_last(decoder):
    """The ``(V, C, B)`` layout: each level's Z is one MatMul of the transposed conv weight ``(S * C_out, C_in)``
    with ``h (V_coarse, C_in, B)``, and the output is reordered by one Gather of whole vertices (mesh order) and
    one Transpose (no Gather of 3-float rows)."""
    f = fuse(decoder)
    model = fused_model(f)
    inits = {t.name: numpy_helper.to_array(t) for t in model.graph.initializer}
    for i, lv in enumerate(f.levels, start=1):
        s, cin, cout = lv.weight.shape
        z = next(n for n in model.graph.node if n.output[0] == f"z{i}")
        assert z.op_type == "MatMul" and inits[z.input[0]].shape == (s * cout, cin)
        np.testing.assert_allclose(inits[z.input[0]][cout:2 * cout], lv.weight[1].T.astype(np.float32))
    last = next(n for n in model.graph.node if n.output[0] == "displacement")
    assert last.op_type == "Transpose" and list(last.attribute[0].ints) == [2, 0, 1]
    mesh = next(n for n in model.graph.node if n.output[0] == last.input[0])
    assert mesh.op_type == "Gather" and inits[mesh.input[1]].shape == (5094,)


def test_every_level_is_sorted_so_its_blocks_pad_little(decoder):
    """Each level's rows are sorted by their number of terms, the last level's too (its output goes back to mesh
    order through ``output_rows``, a permutation), so the blocks store few zero-weight terms."""
    f = fuse(decoder)
    assert np.array_equal(np.sort(f.output_rows), np.arange(5094))
    assert not np.array_equal(f.output_rows, np.arange(5094))  # the mesh order is not the sorted one
    stored, terms = [], []
    for lv in f.levels:
        t = np.count_nonzero(lv.values, axis=1)
        assert np.all(np.diff(t) >= 0)
        stored.append(sum((hi - lo) * k for lo, hi, k in lv.blocks()))
        terms.append(int(t.sum()))
    assert stored[-1] <= 1.03 * terms[-1]  # in mesh order the last level stored ~22 % more (the padding)
    assert sum(stored) <= 1.05 * sum(terms)  # a few blocks of the smallest levels pad more


def test_sparse_fed_alternative_is_the_same_function(decoder):
    """benchmarks.sparse_graph (SparseToDenseMatMul with the matrices fed at run time) computes what the fused
    graph computes, so the benchmark times like for like."""
    from benchmarks.sparse_graph import SparseFedDecoder

    f = fuse(decoder)
    x = _x(6, seed=3).numpy()
    ref = _run(fused_model(f), x)
    out = SparseFedDecoder(f).run(x)
    assert out.shape == ref.shape == (6, 5094, 3)
    assert np.abs(out - ref).max() <= PARITY_MM and np.abs(ref).max() > 1.0


def test_the_benchmarks_smaller_decoder_is_fused_exactly_with_fewer_flops(decoder, face):
    """The smaller S2D-Dec that benchmarks.run times for the procedural face (docs/performance_small_model.md)
    goes through the same fused graph within the parity bound, with under half the full size's FLOPs."""
    from types import SimpleNamespace

    from benchmarks.faces_fused import SMALL_CHANNELS, small_decoder

    small = small_decoder(SimpleNamespace(face=SimpleNamespace(neutral=face[0], faces=face[1])))
    assert small.channels == SMALL_CHANNELS and small.num_vertices == 5094
    f = fuse(small)
    x = _x(4, seed=5)
    with torch.no_grad():
        ref = small(x).numpy()
    out = _run(fused_model(f), x.numpy())
    assert np.abs(out - ref).max() <= PARITY_MM and np.abs(ref).max() > 0.01
    assert flops_per_frame(f)["total"] < 0.5 * flops_per_frame(fuse(decoder))["total"]


def test_the_runtime_runs_the_fused_graph_like_the_reference(decoder, face, reference_onnx, tmp_path):
    """FaceMotion (contract checks, S2dDecoder, concurrent 16-frame runs) on a models folder with the fused
    decoder: the reference graph's output within the parity bound, bit-identical for 1 and 2 threads."""
    from facemotion_runtime import FaceMotion

    from export.export_decoder import export_fused_decoder, write_face
    from export.export_generator import export_generator
    from export.manifest import write_manifest
    from tests._standins import LABELS, StandInGenerator, prototypes

    v, f, lm = face
    export_fused_decoder(decoder, tmp_path / "decoder.onnx", num_vertices=len(v), topology_hash=faces_hash(f, len(v)),
                         landmarks=lm)
    export_generator(StandInGenerator(seed=0), tmp_path / "generator.onnx", labels=LABELS, prototypes=prototypes(),
                     training_data="stand-in", training_command="tests/_standins.py")
    write_face(tmp_path / "face.ply", v, f)
    write_manifest(tmp_path)
    one, two = FaceMotion.load(tmp_path, threads=1), FaceMotion.load(tmp_path, threads=2)
    assert one.decode_chunk == DECODE_CHUNK
    x = _x(30, seed=9).numpy()  # two runs of 16 and 14 frames
    ref = _run(onnx.load(str(reference_onnx)), x)
    out = one.decode(x)
    assert out.shape == (30, 5094, 3) and np.abs(out - ref).max() <= PARITY_MM
    np.testing.assert_array_equal(two.decode(x), out)
    seq = two.generate([LABELS[0], LABELS[1]], seed=0)
    assert seq.vertices.shape == (30, 5094, 3) and np.isfinite(seq.vertices).all()
