"""The 4D synthesiser: timing, style, deformation transfer, transitions, presets, CoMA layout, CLI."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import trimesh

from training.data.dataset import FaceData
from training.data.recipes import COMA_LABELS, COMA_RECIPES, EMOTION_RECIPES, recipe_weights
from training.data.rig import Rig
from training.data.synth.coma_layout import write_coma_layout
from training.data.synth.generate import Synthesiser, build_transitions, synthesise
from training.data.synth.presets import PRESETS, build_preset, cached_preset
from training.data.synth.subjects import apex_weights
from training.data.synth.timing import MAX_FRAMES, MIN_FRAMES, envelope, sample_timing
from training.data.synth.transfer import DeformationTransfer

ICT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "ict-face"
needs_ict = pytest.mark.skipif(not (ICT / "neutral.obj").is_file() and not os.environ.get("FACEMOTION_ICT"),
                               reason=f"ICT-FaceKit not found at {ICT} (../shared/data/ict-face)")
SIDED = {"browDown", "browInnerUp", "browOuterUp", "cheekSquint", "eyeSquint", "eyeWide", "mouthDimple",
         "mouthFrown", "mouthLowerDown", "mouthPress", "mouthSmile", "mouthStretch", "mouthUpperUp", "noseSneer"}


def toy_rig() -> Rig:
    """A 642-vertex sphere (radius 100 mm) with smooth bump shapes for every recipe name, and 6 identity modes."""
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=100.0)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces, dtype=np.int64)
    rng = np.random.default_rng(7)
    bases = sorted({k for r in (*COMA_RECIPES.values(), *EMOTION_RECIPES.values()) for k in r}
                   | {"mouthRight", "jawRight"})
    names = sorted(n for b in bases for n in ([b + "_L", b + "_R"] if b in SIDED else [b]))
    deltas = []
    for name in names:
        c = rng.normal(size=3)
        c[2] = abs(c[2]) + 0.5  # the "face" is the +z half
        c[0] = abs(c[0]) * (1 if name.endswith("_L") else -1 if name.endswith("_R") else 0)
        c = 100 * c / np.linalg.norm(c)
        bump = np.exp(-np.sum((v - c) ** 2, axis=1) / (2 * 30.0**2))
        deltas.append(bump[:, None] * rng.normal(scale=10.0, size=3))
    ident = []
    for m in range(6):  # low-frequency radial reshaping: changes normals and local scale
        d = rng.normal(size=3)
        ident.append(v * (0.08 / (m + 1) * np.sin(v @ d / 60.0))[:, None])
    return Rig("toy", v, f, np.arange(68), names, np.stack(deltas), np.stack(ident))


@pytest.fixture(scope="module")
def rig() -> Rig:
    return toy_rig()


@pytest.fixture(scope="module")
def coma(rig) -> FaceData:
    return synthesise(rig, 12, COMA_LABELS, seed=3, progress=False)


def disp(take, data):
    """Per-frame mean displacement (mm) of the 5 % most displaced vertices."""
    d = np.linalg.norm(take.vertices - data.neutrals[take.subject], axis=2)
    k = max(1, d.shape[1] // 20)
    return np.sort(d, axis=1)[:, -k:].mean(axis=1)


def test_timing_envelope():
    rng = np.random.default_rng(0)
    for speed in (0.75, 1.0, 1.35):
        for _ in range(30):
            tm = sample_timing(rng, speed)
            assert MIN_FRAMES <= tm.num_frames <= MAX_FRAMES
            env = envelope(np.arange(tm.num_frames), tm)
            assert env[0] == 0 and env[-1] == 0 and env[tm.apex] == 1
            rise = np.diff(env[: tm.apex + 1])
            assert rise.min() >= 0  # monotone onset


def test_takes_counts_neutral_ends_and_apex(coma):
    assert len(coma.takes) == 12 * 13 and coma.subjects == [f"subj{i:03d}" for i in range(12)]
    assert coma.labels == sorted(COMA_LABELS)
    for take in coma.takes:
        assert take.kind == "expression" and take.vertices.dtype == np.float32
        assert MIN_FRAMES <= len(take.vertices) <= MAX_FRAMES
        d = disp(take, coma)
        assert d[0] < 0.25 and d[-1] < 0.25  # neutral up to the 0.05 mm vertex noise
        if take.label != "neutral":
            assert d[take.apex] >= 0.85 * d.max() and d[take.apex] > 5 * d[0], take.label
            hold = np.flatnonzero(d >= 0.8 * d.max())
            assert hold.min() <= take.apex <= hold.max()


def test_subject_styles_differ(rig, coma):
    synth = Synthesiser(rig, seed=3)
    subs = synth.subjects(12)
    smile = np.stack([apex_weights(rig, s, "high_smile", COMA_RECIPES["high_smile"]) for s in subs])
    assert np.std(smile, axis=0).max() > 0.05  # jittered weights and intensities
    li, ri = rig.shape_index("mouthSmile_L"), rig.shape_index("mouthSmile_R")
    lopsided = np.abs(smile[:, li] - smile[:, ri]) / np.maximum(smile[:, [li, ri]].max(1), 1e-9)
    assert lopsided.max() > 0.3
    brow = np.stack([apex_weights(rig, s, "eyebrow", COMA_RECIPES["eyebrow"]) for s in subs])
    bl, br = rig.shape_index("browOuterUp_L"), rig.shape_index("browOuterUp_R")
    one_brow = [s for s in subs if s.one_brow]
    assert one_brow, "some subject should raise one brow"
    for s in one_brow:
        w = brow[s.index]
        assert min(w[bl], w[br]) < 0.3 * max(w[bl], w[br])
    side = np.stack([apex_weights(rig, s, "mouth_side", COMA_RECIPES["mouth_side"]) for s in subs])
    went_left = side[:, rig.shape_index("mouthLeft")] > 0
    assert went_left.any() and (~went_left).any()
    assert np.all(went_left == (side[:, rig.shape_index("mouthRight")] == 0))
    lengths = [len(t.vertices) for t in coma.select(labels=["mouth_open"]).takes]
    assert len(set(lengths)) > 4  # timing varies by subject
    neutrals = np.stack([coma.neutrals[s] for s in coma.subjects])
    assert np.linalg.norm(neutrals - rig.neutral, axis=2).mean() > 1.0  # identities differ from generic


def test_transfer_depends_on_identity(rig):
    synth = Synthesiser(rig, seed=0, noise_mm=0.0, jitter=0.0)
    a, b = synth.subjects(2)
    w = recipe_weights(rig, COMA_RECIPES["mouth_extreme"])[None]
    da = synth.pose(a, w, None)[0] - synth.neutral(a)
    db = synth.pose(b, w, None)[0] - synth.neutral(b)
    assert np.linalg.norm(da - db) > 0.02 * np.linalg.norm(da)
    lin = Synthesiser(rig, seed=0, transfer=False, noise_mm=0.0, jitter=0.0)
    la = lin.pose(a, w, None)[0] - lin.neutral(a)
    lb = lin.pose(b, w, None)[0] - lin.neutral(b)
    np.testing.assert_allclose(la, lb, atol=1e-4)
    dt = DeformationTransfer(rig.neutral, rig.faces)
    eye = dt.matrices(rig.neutral)  # onto the generic neutral itself: the identity map
    np.testing.assert_allclose(eye, np.broadcast_to(np.eye(3), eye.shape), atol=1e-5)
    # a uniformly scaled (and rotated) subject gets scaled (and rotated) displacements
    rot = trimesh.transformations.rotation_matrix(0.3, [0, 1, 0])[:3, :3]
    m = dt.matrices(1.2 * rig.neutral @ rot.T)
    np.testing.assert_allclose(m, np.broadcast_to(1.2 * rot, m.shape), atol=1e-4)


def test_determinism(rig):
    a = synthesise(rig, [0, 2], ["eyebrow", "mouth_open"], seed=5, progress=False)
    b = synthesise(rig, [0, 2], ["eyebrow", "mouth_open"], seed=5, progress=False)
    c = synthesise(rig, [0, 2], ["eyebrow", "mouth_open"], seed=6, progress=False)
    for x, y in zip(a.takes, b.takes):
        np.testing.assert_array_equal(x.vertices, y.vertices)
        assert x.apex == y.apex
    assert any(x.vertices.shape != z.vertices.shape or not np.array_equal(x.vertices, z.vertices)
               for x, z in zip(a.takes, c.takes))
    # subject i does not depend on how many subjects were asked for
    d = synthesise(rig, 3, ["eyebrow"], seed=5, progress=False)
    np.testing.assert_array_equal(d.takes[2].vertices, a.takes[2].vertices)


def test_frame_step_keeps_apex(rig):
    full = synthesise(rig, 2, ["high_smile", "mouth_side"], seed=1, progress=False, noise_mm=0.0)
    step = synthesise(rig, 2, ["high_smile", "mouth_side"], seed=1, progress=False, noise_mm=0.0, frame_step=4)
    for f, s in zip(full.takes, step.takes):
        assert len(s.vertices) in (len(f.vertices) // 4, len(f.vertices) // 4 + 1)
        np.testing.assert_allclose(s.vertices[s.apex], f.vertices[f.apex], atol=1e-4)


def test_transitions_connect_apexes(rig):
    pairs = [("high_smile", "eyebrow"), ("neutral", "mouth_open"), ("mouth_side", "bareteeth")]
    tr = build_transitions(rig, pairs, subjects=3, seed=2, progress=False, noise_mm=0.0)
    ex = synthesise(rig, 3, ["neutral", "high_smile", "eyebrow", "mouth_open", "mouth_side", "bareteeth"],
                    seed=2, progress=False, noise_mm=0.0)
    apex = {(t.subject, t.label): t.vertices[t.apex] for t in ex.takes}
    assert len(tr.takes) == 9
    for t in tr.takes:
        assert t.kind == "transition" and t.end_label is not None and 20 <= len(t.vertices) <= 45
        np.testing.assert_allclose(t.vertices[0], apex[(t.subject, t.label)], atol=1e-4)
        np.testing.assert_allclose(t.vertices[-1], apex[(t.subject, t.end_label)], atol=1e-4)
        mid = t.vertices[len(t.vertices) // 2]
        assert np.abs(mid - t.vertices[0]).max() > 0.1 and np.abs(mid - t.vertices[-1]).max() > 0.1


def test_presets_cache_and_save(rig, tmp_path, monkeypatch):
    monkeypatch.setenv("FACEMOTION_CACHE", str(tmp_path / "cache"))
    assert PRESETS["coma-like"].subjects == 12 and len(PRESETS["coma-like"].labels) == 13
    assert PRESETS["emotions"].subjects >= 50 and len(PRESETS["emotions"].labels) == 7
    a = cached_preset("coma-like", rig, seed=0, frame_step=5, progress=False)
    files = list((tmp_path / "cache" / "synth").glob("*.npz"))
    assert len(files) == 1 and a.source == "synth:coma-like:toy"
    b = cached_preset("coma-like", rig, seed=0, frame_step=5, progress=False)  # loaded from the file
    assert len(b.takes) == 156 and [t.apex for t in a.takes] == [t.apex for t in b.takes]
    np.testing.assert_array_equal(a.takes[7].vertices, b.takes[7].vertices)
    direct = build_preset("coma-like", rig, seed=0, frame_step=5, progress=False)
    np.testing.assert_array_equal(direct.takes[7].vertices, a.takes[7].vertices)


def test_concurrent_saves_of_one_file_do_not_collide(coma, tmp_path):
    """Parallel evaluation processes write the same cache file: each writer needs its own temporary."""
    from concurrent.futures import ThreadPoolExecutor

    path = tmp_path / "shared.npz"
    with ThreadPoolExecutor(4) as pool:
        list(pool.map(lambda _: coma.save(path), range(16)))  # a fixed temporary name fails here
    back = FaceData.load(path)
    assert len(back.takes) == len(coma.takes)
    np.testing.assert_array_equal(back.takes[-1].vertices, coma.takes[-1].vertices)
    assert [p.name for p in tmp_path.iterdir()] == ["shared.npz"]  # no temporaries left behind


def test_coma_layout_round_trip(rig, tmp_path):
    data = synthesise(rig, 2, ["neutral", "eyebrow"], seed=0, frame_step=10, progress=False)
    root = write_coma_layout(data, tmp_path / "coma", progress=False)
    assert (root / "units.txt").read_text().strip() == "m"
    take = data.takes[3]
    files = sorted((root / take.subject / take.label).glob("*.ply"))
    assert len(files) == len(take.vertices) and files[0].name == f"{take.label}.000000.ply"
    mesh = trimesh.load(files[take.apex], process=False)
    np.testing.assert_allclose(np.asarray(mesh.vertices) * 1000, take.vertices[take.apex], atol=1e-3)
    readers = pytest.importorskip("training.data.readers")
    back = readers.read_coma(root)
    assert sorted(back.subjects) == data.subjects and len(back.takes) == 4
    got = {(t.subject, t.label): t.vertices for t in back.takes}
    for t in data.takes:
        np.testing.assert_allclose(got[(t.subject, t.label)], t.vertices, atol=1e-3)
    np.testing.assert_array_equal(back.landmarks, data.landmarks)


def test_cli(rig, tmp_path, monkeypatch):
    from training.data import build

    assert build.parse_pairs("eyebrow:neutral,neutral:bareteeth", COMA_LABELS) == [
        ("eyebrow", "neutral"), ("neutral", "bareteeth")]
    assert build.main(["--preset", "coma-like", "--rig", "nosuch", "--out", str(tmp_path)]) == 2
    monkeypatch.setattr(build, "get_rig", lambda name: rig)
    monkeypatch.setattr("training.data.synth.presets.get_rig", lambda name: rig)
    rc = build.main(["--preset", "coma-like", "--rig", "toy", "--out", str(tmp_path), "--frame-step", "8",
                     "--transitions", "eyebrow:neutral", "--quiet"])
    assert rc == 0
    data = FaceData.load(tmp_path / "coma-like-toy-seed0.npz")
    assert len(data.takes) == 156 and data.takes[0].apex is not None
    tr = FaceData.load(tmp_path / "coma-like-toy-seed0-transitions.npz")
    assert {(t.label, t.end_label) for t in tr.takes} == {("eyebrow", "neutral")} and len(tr.takes) == 12


@pytest.mark.slow
def test_cli_augment_hook(rig, tmp_path, monkeypatch):
    from training.data import build

    monkeypatch.setattr(build, "get_rig", lambda name: rig)
    assert build.main(["--preset", "emotions", "--rig", "toy", "--out", str(tmp_path), "--frame-step", "12",
                       "--augment", "--quiet"]) == 0
    assert (tmp_path / "emotions-toy-seed0-augmented-transitions.npz").is_file()


@needs_ict
def test_ict_takes_and_transfer():
    from training.data.rig_files import load_ict_rig

    rig = load_ict_rig()
    data = synthesise(rig, 2, ["mouth_extreme", "eyebrow"], seed=0, progress=False, frame_step=4)
    assert data.num_vertices == 11248
    for t in data.takes:
        d = disp(t, data)
        assert d[t.apex] > 2.0 and d[0] < 0.25 and d[-1] < 0.25
    synth = Synthesiser(rig, noise_mm=0.0, jitter=0.0)
    a, b = synth.subjects(2)
    w = recipe_weights(rig, COMA_RECIPES["mouth_extreme"])[None]
    da = synth.pose(a, w, None)[0] - synth.neutral(a)
    db = synth.pose(b, w, None)[0] - synth.neutral(b)
    rel = np.linalg.norm(da - db) / np.linalg.norm(da)
    assert 0.02 < rel < 0.5


def test_transfer_breaks_linearity(rig):
    from training.data.synth import linearity

    labels = ["eyebrow", "high_smile", "mouth_extreme", "mouth_side"]
    kw = dict(seed=0, frame_step=12, progress=False, noise_mm=0.0)
    errs = {}
    for transfer in (True, False):
        train = linearity.displacements(synthesise(rig, [0, 1, 2, 3], labels, transfer=transfer, **kw))
        test = linearity.displacements(synthesise(rig, [4, 5], labels, transfer=transfer, **kw))
        errs[transfer] = linearity.pca_errors(train, test, [38, len(train)])
    k = max(errs[True])
    assert errs[False][k][1] < 1e-3  # linear: the training subjects' span holds every subject
    assert errs[True][k][1] > 10 * errs[False][k][1] and errs[True][k][1] > 3 * errs[True][k][0]


def test_emotions_preset_on_toy(rig):
    data = build_preset("emotions", rig, frame_step=10, progress=False)
    assert len(data.subjects) == PRESETS["emotions"].subjects and len(data.takes) == 7 * len(data.subjects)
    assert data.labels == sorted(["neutral", "angry", "disgust", "fear", "happy", "sad", "surprise"])


def test_procedural_rig_takes():
    procedural = pytest.importorskip("training.data.procedural")
    import warnings

    rig = procedural.make_rig()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # every recipe name exists on our rig
        data = synthesise(rig, 2, ["eyebrow", "mouth_extreme", "happy"], seed=0, frame_step=3, progress=False)
    for t in data.takes:
        d = disp(t, data)
        assert d[t.apex] > 2.0 and d[0] < 0.25 and d[-1] < 0.25, t.label
    synth = Synthesiser(rig, noise_mm=0.0, jitter=0.0)
    a, b = synth.subjects(2)
    w = recipe_weights(rig, COMA_RECIPES["mouth_extreme"])[None]
    da = synth.pose(a, w, None)[0] - synth.neutral(a)
    db = synth.pose(b, w, None)[0] - synth.neutral(b)
    assert np.linalg.norm(da - db) > 0.02 * np.linalg.norm(da)
