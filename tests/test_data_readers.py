"""Dataset readers (CoMA, VOCASET, mesh folder) on tiny files written here, and the splits."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
from facemotion_runtime.errors import FaceMotionError, LabelError
from facemotion_runtime.mesh_io import write_mesh

from training.data.readers import (
    BadFileError,
    DatasetError,
    EmptyDatasetError,
    MissingFramesError,
    VertexCountError,
    read_coma,
    read_mesh_folder,
)
from training.data.readers_vocaset import read_vocaset
from training.data.splits import apply_split, expression_folds, holdout, identity_folds

N = 80  # vertices of the tiny test mesh
LM = list(range(0, 68))


def _grid(n: int = N, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A small triangle strip of n vertices with random-ish coordinates (metres)."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3)) * 0.05
    f = np.array([[i, i + 1, i + 2] for i in range(n - 2)], dtype=np.int64)
    return v, f


def _write_coma(root, subjects=("FaceTalk_a", "FaceTalk_b"), exprs=("bareteeth", "neutral"), frames=4,
                landmarks=True):
    base, faces = _grid()
    truth = {}
    for si, s in enumerate(subjects):
        for ei, e in enumerate(exprs):
            d = root / s / e
            d.mkdir(parents=True)
            for t in range(frames):
                v = base + 0.001 * (si + 1) + 0.0005 * t * (ei + 1)
                truth[(s, e, t)] = v
                write_mesh(d / f"{e}.{t:06d}.ply", v, faces)
    if landmarks:
        (root / "landmarks.json").write_text(json.dumps({"multi_pie_68": LM}))
    return truth, faces


def test_coma_reads_mm_takes_and_neutral(tmp_path):
    truth, faces = _write_coma(tmp_path)
    data = read_coma(tmp_path)
    assert data.subjects == ["FaceTalk_a", "FaceTalk_b"]
    assert sorted({(t.subject, t.label) for t in data.takes}) == [
        ("FaceTalk_a", "bareteeth"), ("FaceTalk_a", "neutral"), ("FaceTalk_b", "bareteeth"), ("FaceTalk_b", "neutral")]
    take = next(t for t in data.takes if t.subject == "FaceTalk_b" and t.label == "bareteeth")
    assert take.vertices.shape == (4, N, 3) and take.vertices.dtype == np.float32
    np.testing.assert_allclose(take.vertices[2], truth[("FaceTalk_b", "bareteeth", 2)] * 1000, atol=1e-3)
    # the 'neutral' take's first frame is the neutral, even though 'bareteeth' comes first
    np.testing.assert_allclose(data.neutrals["FaceTalk_a"], truth[("FaceTalk_a", "neutral", 0)] * 1000, atol=1e-3)
    np.testing.assert_array_equal(data.faces, faces)
    np.testing.assert_array_equal(data.landmarks, LM)


def test_coma_filters_step_units_and_first_take_neutral(tmp_path):
    truth, _ = _write_coma(tmp_path, exprs=("bareteeth", "eyebrow"), frames=5)
    (tmp_path / "units.txt").write_text("cm\n")
    data = read_coma(tmp_path, subjects=["FaceTalk_b"], expressions=["eyebrow"], frame_step=2,
                     landmarks=np.arange(68))
    assert [(t.subject, t.label, len(t.vertices)) for t in data.takes] == [("FaceTalk_b", "eyebrow", 3)]
    np.testing.assert_allclose(data.takes[0].vertices[1], truth[("FaceTalk_b", "eyebrow", 2)] * 10, atol=1e-4)
    np.testing.assert_allclose(data.neutrals["FaceTalk_b"], truth[("FaceTalk_b", "eyebrow", 0)] * 10, atol=1e-4)
    full = read_coma(tmp_path)  # no neutral take: first frame of the first take (bareteeth)
    np.testing.assert_allclose(full.neutrals["FaceTalk_a"], truth[("FaceTalk_a", "bareteeth", 0)] * 10, atol=1e-4)


def test_coma_malformed(tmp_path):
    _write_coma(tmp_path / "gap")
    (tmp_path / "gap/FaceTalk_a/bareteeth/bareteeth.000002.ply").unlink()
    with pytest.raises(MissingFramesError, match=r"FaceTalk_a/bareteeth.*missing frames 2\.\.2"):
        read_coma(tmp_path / "gap")

    _write_coma(tmp_path / "mixed")
    v, f = _grid(N + 3)
    write_mesh(tmp_path / "mixed/FaceTalk_b/neutral/neutral.000003.ply", v, f)
    with pytest.raises(VertexCountError, match=r"neutral\.000003\.ply has 83 vertices"):
        read_coma(tmp_path / "mixed")

    _write_coma(tmp_path / "empty")
    (tmp_path / "empty/FaceTalk_c/bareteeth").mkdir(parents=True)
    with pytest.raises(EmptyDatasetError, match=r"FaceTalk_c/bareteeth holds no"):
        read_coma(tmp_path / "empty")
    (tmp_path / "nothing").mkdir()
    with pytest.raises(EmptyDatasetError, match="holds no subject"):
        read_coma(tmp_path / "nothing")

    _write_coma(tmp_path / "nolm", landmarks=False)
    with pytest.raises(DatasetError, match="landmarks.json"):
        read_coma(tmp_path / "nolm")
    with pytest.raises(BadFileError, match="outside"):
        read_coma(tmp_path / "nolm", landmarks=[0, 1, N + 5])
    with pytest.raises(EmptyDatasetError, match="no subject folder"):
        read_coma(tmp_path / "nolm", subjects=["nobody"], landmarks=LM)

    bad = tmp_path / "corrupt"
    _write_coma(bad)
    (bad / "FaceTalk_a/neutral/neutral.000001.ply").write_bytes(b"ply\nformat nonsense\n")
    with pytest.raises(FaceMotionError, match=r"neutral\.000001\.ply"):
        read_coma(bad)


def test_mesh_folder_natural_order_and_errors(tmp_path):
    base, faces = _grid()
    d = tmp_path / "smile"
    d.mkdir()
    for t in (1, 2, 10, 3, 4, 5, 6, 7, 8, 9):  # f10 must come last, not after f1
        write_mesh(d / f"f{t}.obj", base + t, faces)
    (d / "landmarks.json").write_text(json.dumps(LM))
    data = read_mesh_folder(d, subject="alice")
    take = data.takes[0]
    assert (take.subject, take.label, take.vertices.shape) == ("alice", "smile", (10, N, 3))
    np.testing.assert_allclose(take.vertices[:, 0, 0] - base[0, 0], np.arange(1, 11), atol=1e-4)
    np.testing.assert_allclose(data.neutrals["alice"], base + 1, atol=1e-4)
    m = read_mesh_folder(d, label="x", units="m")
    np.testing.assert_allclose(m.takes[0].vertices[0], (base + 1) * 1000, rtol=1e-5)

    (d / "f5.obj").unlink()
    with pytest.raises(MissingFramesError, match="missing frames 5..5"):
        read_mesh_folder(d)
    (tmp_path / "none").mkdir()
    with pytest.raises(EmptyDatasetError, match="holds no .ply/.obj"):
        read_mesh_folder(tmp_path / "none")


def _write_vocaset(root, n_frames=(5, 3), template=True):
    rng = np.random.default_rng(1)
    base, faces = _grid()
    verts = rng.normal(size=(sum(n_frames) * 2, N, 3)).astype(np.float32) * 0.01
    np.save(root / "data_verts.npy", verts)
    templates = {s: base + i * 0.01 for i, s in enumerate(["FaceTalk_x", "FaceTalk_y"])}
    idx, row = {}, 0
    for s in templates:
        idx[s] = {}
        for k, n in enumerate(n_frames):
            idx[s][f"sentence{k + 1:02d}"] = {f + 1: np.int64(row + f) for f in range(n)}
            row += n
    with open(root / "templates.pkl", "wb") as fh:
        pickle.dump(templates, fh, protocol=2)
    with open(root / "subj_seq_to_idx.pkl", "wb") as fh:
        pickle.dump(idx, fh)
    if template:
        write_mesh(root / "FLAME_sample.ply", base, faces)
    (root / "landmarks.json").write_text(json.dumps(LM))
    return verts, templates, idx


def test_vocaset_reads_rows_in_mm(tmp_path):
    verts, templates, idx = _write_vocaset(tmp_path)
    data = read_vocaset(tmp_path)
    assert [(t.subject, t.label, len(t.vertices)) for t in data.takes] == [
        ("FaceTalk_x", "sentence01", 5), ("FaceTalk_x", "sentence02", 3),
        ("FaceTalk_y", "sentence01", 5), ("FaceTalk_y", "sentence02", 3)]
    take = data.takes[3]
    rows = [int(idx["FaceTalk_y"]["sentence02"][f]) for f in (1, 2, 3)]
    np.testing.assert_allclose(take.vertices, verts[rows] * 1000, rtol=1e-5)
    np.testing.assert_allclose(data.neutrals["FaceTalk_y"], templates["FaceTalk_y"] * 1000, rtol=1e-5)
    sub = read_vocaset(tmp_path, subjects=["FaceTalk_x"], sentences=["sentence01"], frame_step=2)
    assert [len(t.vertices) for t in sub.takes] == [3]


def test_vocaset_malformed(tmp_path):
    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    for name in ("evil", "trunc", "gap", "rows", "count", "notmpl"):
        (tmp_path / name).mkdir()
        _write_vocaset(tmp_path / name, template=name != "notmpl")
    with open(tmp_path / "evil/templates.pkl", "wb") as fh:
        pickle.dump({"FaceTalk_x": Evil()}, fh)
    with pytest.raises(BadFileError, match=r"templates\.pkl is not a valid.*builtins\.print"):
        read_vocaset(tmp_path / "evil")
    p = tmp_path / "trunc/subj_seq_to_idx.pkl"
    p.write_bytes(p.read_bytes()[:20])
    with pytest.raises(BadFileError, match=r"subj_seq_to_idx\.pkl is not a valid"):
        read_vocaset(tmp_path / "trunc")
    idx = {"FaceTalk_x": {"sentence01": {1: 0, 2: 1, 4: 2}}}
    with open(tmp_path / "gap/subj_seq_to_idx.pkl", "wb") as fh:
        pickle.dump(idx, fh)
    with pytest.raises(MissingFramesError, match=r"FaceTalk_x/sentence01.*missing frames 3\.\.3"):
        read_vocaset(tmp_path / "gap")
    idx = {"FaceTalk_x": {"sentence01": {1: 0, 2: 999}}}
    with open(tmp_path / "rows/subj_seq_to_idx.pkl", "wb") as fh:
        pickle.dump(idx, fh)
    with pytest.raises(BadFileError, match="rows outside"):
        read_vocaset(tmp_path / "rows")
    with open(tmp_path / "count/templates.pkl", "wb") as fh:
        pickle.dump({"FaceTalk_x": np.zeros((N - 1, 3)), "FaceTalk_y": np.zeros((N, 3))}, fh)
    with pytest.raises(VertexCountError, match="template of FaceTalk_x"):
        read_vocaset(tmp_path / "count")
    with pytest.raises(EmptyDatasetError, match="FLAME_sample.ply"):
        read_vocaset(tmp_path / "notmpl")
    with pytest.raises(EmptyDatasetError, match="data_verts.npy is missing"):
        read_vocaset(tmp_path)


COMA_SUBJECTS = [f"FaceTalk_{i:02d}" for i in range(12)]
COMA_LABELS = ["neutral", "bareteeth", "cheeks_in", "eyebrow", "high_smile", "lips_back", "lips_up",
               "mouth_down", "mouth_extreme", "mouth_middle", "mouth_open", "mouth_side", "mouth_up"]


def test_identity_and_expression_folds_are_disjoint_and_cover():
    folds = identity_folds(list(reversed(COMA_SUBJECTS)))
    assert len(folds) == 4
    for f in folds:
        assert (len(f.train), len(f.test)) == (9, 3) and not set(f.train) & set(f.test)
        assert set(f.train) | set(f.test) == set(COMA_SUBJECTS)
    assert sorted(s for f in folds for s in f.test) == COMA_SUBJECTS  # each tested exactly once
    assert folds == identity_folds(COMA_SUBJECTS)  # deterministic, order-independent
    shuffled = identity_folds(COMA_SUBJECTS, shuffle_seed=3)
    assert shuffled == identity_folds(COMA_SUBJECTS, shuffle_seed=3) and shuffled != folds

    ef = expression_folds(COMA_LABELS)
    for f in ef:
        assert "neutral" in f.train and (len(f.train), len(f.test)) == (10, 3)  # 9 + neutral / 3
        assert not set(f.train) & set(f.test)
    assert sorted(x for f in ef for x in f.test) == sorted(COMA_LABELS[1:])


def test_holdout_and_apply(tmp_path):
    h = holdout(COMA_SUBJECTS, 10, seed=0)
    assert len(h.test) == 10 and len(h.train) == 2 and h == holdout(COMA_SUBJECTS, 10, seed=0)
    assert holdout(COMA_SUBJECTS, 10, seed=1) != h
    e = holdout(COMA_LABELS, ["mouth_side", "eyebrow"], by="label")
    assert e.test == ["eyebrow", "mouth_side"] and len(e.train) == 11 and "neutral" in e.train
    with pytest.raises(LabelError, match="not among"):
        holdout(COMA_LABELS, ["smile"], by="label")
    with pytest.raises(LabelError, match="cannot be held out"):
        holdout(COMA_LABELS, ["neutral"], by="label")
    assert "neutral" not in holdout(COMA_LABELS, 12 - 1, seed=5, by="label").test

    _write_coma(tmp_path, subjects=("a", "b", "c"), exprs=("bareteeth", "eyebrow", "neutral"), frames=2)
    data = read_coma(tmp_path)
    train, test = apply_split(data, holdout(data.subjects, ["b"]))
    assert train.subjects == ["a", "c"] and {t.subject for t in test.takes} == {"b"}
    train, test = apply_split(data, expression_folds(data.labels, k=2)[0])
    assert {t.label for t in test.takes} == {"bareteeth"} and "eyebrow" in train.labels
