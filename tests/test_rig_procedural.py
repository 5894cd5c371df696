"""The procedural face rig: topology, landmarks, jaw rotation, muscles, identities, determinism, speed."""

from __future__ import annotations

import time

import numpy as np
import pytest
from facemotion_runtime.errors import InputError

from training.data.procedural import ProceduralRig, make_rig
from training.data.procedural.expressions import SHAPE_NAMES
from training.data.procedural.jaw import JAW_SHAPES
from training.data.rig import Rig

ICT_NAMES = ["browDown_L", "browDown_R", "browInnerUp_L", "browInnerUp_R", "browOuterUp_L", "browOuterUp_R",
             "cheekPuff_L", "cheekPuff_R", "cheekSquint_L", "cheekSquint_R", "eyeBlink_L", "eyeBlink_R",
             "eyeLookDown_L", "eyeLookDown_R", "eyeLookIn_L", "eyeLookIn_R", "eyeLookOut_L", "eyeLookOut_R",
             "eyeLookUp_L", "eyeLookUp_R", "eyeSquint_L", "eyeSquint_R", "eyeWide_L", "eyeWide_R", "jawForward",
             "jawLeft", "jawOpen", "jawRight", "mouthClose", "mouthDimple_L", "mouthDimple_R", "mouthFrown_L",
             "mouthFrown_R", "mouthFunnel", "mouthLeft", "mouthLowerDown_L", "mouthLowerDown_R", "mouthPress_L",
             "mouthPress_R", "mouthPucker", "mouthRight", "mouthRollLower", "mouthRollUpper", "mouthShrugLower",
             "mouthShrugUpper", "mouthSmile_L", "mouthSmile_R", "mouthStretch_L", "mouthStretch_R",
             "mouthUpperUp_L", "mouthUpperUp_R", "noseSneer_L", "noseSneer_R"]


@pytest.fixture(scope="module")
def rig() -> ProceduralRig:
    return make_rig()


def test_is_a_rig_with_the_ict_shape_names(rig, ict_dir_optional):
    assert isinstance(rig, Rig) and rig.units == "mm"
    assert rig.shape_names == SHAPE_NAMES == sorted(ICT_NAMES)
    if ict_dir_optional is not None:
        assert sorted(p.stem for p in (ict_dir_optional / "expressions").glob("*.obj")) == rig.shape_names
    assert rig.shape_deltas.shape == (len(rig.shape_names), rig.num_vertices, 3)


@pytest.fixture(scope="module")
def ict_dir_optional():
    from conftest import ICT_DIR

    return ICT_DIR if (ICT_DIR / "expressions").is_dir() else None


def test_topology(rig):
    n, f = rig.num_vertices, rig.faces
    assert 4000 <= n <= 6000
    assert f.shape[1] == 3 and f.dtype == np.int64 and f.min() == 0 and f.max() == n - 1
    assert np.all((f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2]))
    assert len(np.unique(np.sort(f, axis=1), axis=0)) == len(f)
    tri = rig.neutral[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    assert area.min() > 1e-3  # mm^2: no degenerate triangle
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert counts.max() <= 2
    # directed edges appear once each: consistent orientation
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    assert len(np.unique(directed, axis=0)) == len(directed)


def test_mirror_map_and_symmetry(rig):
    m = rig.mirror
    assert np.array_equal(np.sort(m), np.arange(rig.num_vertices)) and np.array_equal(m[m], np.arange(len(m)))
    assert np.abs(rig.neutral * [-1, 1, 1] - rig.neutral[m]).max() < 1e-9


def test_outward_orientation_and_size(rig):
    v = rig.neutral
    tri = v[rig.faces]
    signed_volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
    assert signed_volume > 1e5  # mm^3, outward normals around a head-sized volume
    width = np.ptp(v[(np.abs(v[:, 1]) < 20) & (v[:, 2] > 0), 0])  # the face, without the ears
    assert 130 < width < 160
    chin, top = v[rig.landmarks[8], 1], v[:, 1].max()
    assert 180 < top - chin < 220


def test_openings_are_holes(rig):
    g = rig.grid
    for sid in (1, 2, 3):
        lower = np.flatnonzero(g.lower & (g.slit == sid))
        assert len(lower) >= 8
        upper = np.array([g.index(g.row[i], g.col[i]) for i in lower])
        gap = np.linalg.norm(rig.neutral[upper] - rig.neutral[lower], axis=1)
        if sid == 3:  # closed lips in the neutral: the copies coincide
            assert gap.max() < 1e-9
        else:  # open eyes: ~10 mm at the centre
            assert 8.0 < gap.max() < 12.0


def test_landmarks(rig):
    lm, v = rig.landmarks, rig.neutral
    assert lm.shape == (68,) and len(set(lm.tolist())) == 68
    p = v[lm]
    assert abs(p[30, 0]) < 1e-6 and p[30, 2] == pytest.approx(p[:, 2].max())  # nose tip: centred, frontmost
    assert p[36:48, 1].min() > p[48:68, 1].max() + 30  # eyes above the mouth
    assert p[17:27, 1].min() > p[36:48, 1].max()  # brows above the eyes
    assert p[8, 1] == pytest.approx(p[:, 1].min())  # chin lowest
    assert np.all(p[36:42, 0] < 0) and np.all(p[42:48, 0] > 0)  # right eye at -x (subject's right)
    assert np.linalg.norm(p[39] - p[42]) == pytest.approx(2 * abs(p[39, 0]), abs=1e-6)
    mirror = np.arange(68)
    pairs = [(i, 16 - i) for i in range(8)] + [(i, 43 - i) for i in range(17, 22)] + [(31, 35), (32, 34)]
    pairs += [(36, 45), (37, 44), (38, 43), (39, 42), (40, 47), (41, 46), (48, 54), (49, 53), (50, 52),
              (55, 59), (56, 58), (60, 64), (61, 63), (65, 67)]
    for i, j in pairs:
        mirror[i], mirror[j] = j, i
    assert np.abs(p * [-1, 1, 1] - p[mirror]).max() < 1e-6  # left/right symmetric
    g = rig.grid
    assert g.lower[lm[[65, 66, 67]]].all() and not g.lower[lm[[61, 62, 63]]].any()  # inner lips on the slit
    assert g.lower[lm[[40, 41, 46, 47]]].all() and not g.lower[lm[[37, 38, 43, 44]]].any()


def _pose(rig, **named):
    return rig.neutral + rig.expression_deltas(rig.weights(named))


def test_jaw_open_parts_the_lips_by_a_rotation(rig):
    lm = rig.landmarks
    opened = _pose(rig, jawOpen=1.0)
    gap = np.linalg.norm(opened[lm[62]] - opened[lm[66]])
    assert gap > 5.0
    rigid = np.flatnonzero(rig.jaw_weights == 1.0)
    assert len(rigid) > 200 and rig.grid.lower[lm[66]] and rig.jaw_weights[lm[66]] == 1.0
    sub = rigid[:: max(1, len(rigid) // 300)]
    d0 = np.linalg.norm(rig.neutral[sub, None] - rig.neutral[None, sub], axis=-1)
    d1 = np.linalg.norm(opened[sub, None] - opened[None, sub], axis=-1)
    assert np.abs(d1 - d0).max() < 1e-6  # rigid where fully skinned
    lin = rig.neutral + rig.shape_deltas[rig.shape_index("jawOpen")]
    half = _pose(rig, jawOpen=0.5)
    assert np.abs(half - (rig.neutral + 0.5 * (lin - rig.neutral))).max() > 0.05  # not a linear blend
    still = (rig.jaw_weights == 0) & np.all(rig.jaw_linear == 0, axis=(0, 2))
    assert np.abs(opened[still] - rig.neutral[still]).max() == 0
    assert np.allclose(lin, opened)  # the stored row is the pose at weight 1


def test_jaw_sideways_and_forward(rig):
    chin = rig.landmarks[8]
    left = _pose(rig, jawLeft=1.0)[chin] - rig.neutral[chin]
    right = _pose(rig, jawRight=1.0)[chin] - rig.neutral[chin]
    fwd = _pose(rig, jawForward=1.0)[chin] - rig.neutral[chin]
    assert left[0] > 5 and right[0] < -5 and left[0] == pytest.approx(-right[0])
    assert fwd[2] > 4 and abs(fwd[0]) < 1e-9


def test_linear_shapes_blend_linearly(rig):
    rng = np.random.default_rng(1)
    w = rng.uniform(0, 1, (5, len(rig.shape_names)))
    jaw = [rig.shape_index(n) for n in JAW_SHAPES]
    w[:, jaw] = 0
    d = rig.expression_deltas(w)
    assert d.shape == (5, rig.num_vertices, 3)
    assert np.allclose(d, np.tensordot(w, rig.shape_deltas, axes=(1, 0)))
    assert np.allclose(rig.expression_deltas(w[0]), d[0])
    assert np.allclose(rig.expression_deltas(2 * w[:1]), 2 * d[:1])
    with pytest.raises(InputError):
        rig.expression_deltas(w[:, :10])


def test_every_shape_moves_its_region(rig):
    v, lm = rig.neutral, rig.landmarks
    mag = np.linalg.norm(rig.shape_deltas, axis=2)
    assert np.all(mag.max(1) > 1.0)  # each shape moves something by > 1 mm
    assert np.all(mag.max(1) < 35.0)
    y_of_peak = v[mag.argmax(1), 1]
    for name in ("browInnerUp_L", "browDown_R", "browOuterUp_L"):
        assert y_of_peak[rig.shape_index(name)] > v[lm[36:48], 1].max()
    for name in ("mouthSmile_L", "mouthFrown_R", "mouthPucker", "mouthPress_L", "mouthRollLower"):
        assert y_of_peak[rig.shape_index(name)] < v[lm[33], 1]
    # sides: _L moves the subject's left (+x), _R is its mirror
    for name in ("mouthSmile", "eyeBlink", "browInnerUp", "cheekPuff", "noseSneer"):
        dl, dr = rig.shape_deltas[rig.shape_index(name + "_L")], rig.shape_deltas[rig.shape_index(name + "_R")]
        assert v[np.linalg.norm(dl, axis=1).argmax(), 0] > 0
        assert np.abs(dl[rig.mirror] * [-1, 1, 1] - dr).max() < 1e-9
    smile = rig.shape_deltas[rig.shape_index("mouthSmile_L")][lm[54]]
    assert smile[1] > 3 and smile[0] > 2  # the left corner goes up and out
    blink = _pose(rig, eyeBlink_L=1.0)
    assert np.linalg.norm(blink[lm[43]] - blink[lm[47]]) < 0.5  # the left eye closes
    assert np.linalg.norm(blink[lm[37]] - blink[lm[41]]) > 5  # the right eye stays open


def test_identities(rig):
    m = rig.identity_basis
    assert m.shape[0] >= 10 and m.shape[1:] == rig.neutral.shape
    rng = np.random.default_rng(3)
    faces = [rig.subject_neutral(rng.normal(size=len(m))) for _ in range(4)]
    rms = [np.sqrt(((a - b) ** 2).sum(1).mean()) for i, a in enumerate(faces) for b in faces[i + 1:]]
    assert min(rms) > 1.5  # mm: distinct subjects
    per_mode = np.linalg.norm(m, axis=2).max(1)  # mm moved by one sigma
    assert np.all(per_mode > 0.8) and np.all(per_mode < 8.0)
    for _ in range(3):  # +-3 sigma on every mode: no folded (flipped) triangles
        extreme = rig.subject_neutral(3 * np.sign(rng.normal(size=len(m))))
        cos = _fold_cosines(extreme, rig.faces)
        assert cos.min() > 0.0 and np.mean(cos < 0.5) < 0.002


def _fold_cosines(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Cosine between each face normal and the mean normal of its vertices (negative: a fold)."""
    tri = v[f]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    vn = np.zeros_like(v)
    for k in range(3):
        np.add.at(vn, f[:, k], fn)
    vn /= np.linalg.norm(vn, axis=1, keepdims=True)
    avg = vn[f].sum(1)
    return np.einsum("ij,ij->i", fn, avg) / (np.linalg.norm(fn, axis=1) * np.linalg.norm(avg, axis=1))


def test_deterministic_and_fast_to_build():
    t = time.process_time()
    a = make_rig()
    build = time.process_time() - t
    b = make_rig()
    assert build < 2.0
    for name in ("neutral", "faces", "landmarks", "shape_deltas", "identity_basis"):
        assert np.array_equal(getattr(a, name), getattr(b, name))


def test_expression_deltas_speed(rig):
    w = np.random.default_rng(0).uniform(0, 1, (140, len(rig.shape_names)))
    rig.expression_deltas(w[:2])
    t = time.process_time()
    d = rig.expression_deltas(w)
    took = time.process_time() - t
    assert d.shape == (140, rig.num_vertices, 3)
    assert took < 0.5  # CPU seconds (about 0.05 s on an idle core; generous for a loaded CI box)


def test_shapes_do_not_fold_the_surface(rig):
    eye = np.eye(len(rig.shape_names))
    for i, name in enumerate(rig.shape_names):
        if name == "mouthClose":  # only meaningful with jawOpen (as in ARKit): checked below
            continue
        cos = _fold_cosines(rig.neutral + rig.expression_deltas(eye[i]), rig.faces)
        assert cos.min() > 0.0, name
    closed = rig.neutral + rig.expression_deltas(rig.weights({"jawOpen": 1.0, "mouthClose": 1.0}))
    assert _fold_cosines(closed, rig.faces).min() > 0.0
    lm = rig.landmarks
    assert np.linalg.norm(closed[lm[62]] - closed[lm[66]]) < 3.0  # mouthClose closes the lips again
