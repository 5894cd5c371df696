"""Rig folders: the OBJ reader, its cache and errors, ICT-FaceKit, and the recipes on it."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest
from facemotion_runtime.errors import FaceMotionError

from training.data.recipes import (
    COMA_LABELS,
    COMA_RECIPES,
    EMOTION_LABELS,
    EMOTION_RECIPES,
    expand,
    mirror,
    recipe_weights,
)
from training.data.rig import Rig
from training.data.rig_files import RigError, ict_folder, load_ict_rig, load_rig_folder

ICT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "ict-face"
needs_ict = pytest.mark.skipif(not (ICT / "neutral.obj").is_file() and not os.environ.get("FACEMOTION_ICT"),
                               reason=f"ICT-FaceKit not found at {ICT} (../shared/data/ict-face); "
                                      "set $FACEMOTION_ICT to run the ICT tests")

# a 3x3 grid of vertices = 4 quads (8 triangles once read)
GRID = np.array([[x, y, 0.0] for y in range(3) for x in range(3)])
QUADS = [[0, 1, 4, 3], [1, 2, 5, 4], [3, 4, 7, 6], [4, 5, 8, 7]]


def write_obj(path: Path, verts: np.ndarray, faces=QUADS) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [f"v {a:.5f} {b:.5f} {c:.5f}" for a, b, c in verts]
    lines += ["f " + " ".join(str(i + 1) for i in f) for f in faces]
    path.write_text("# test\n" + "\n".join(lines) + "\n")


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setenv("FACEMOTION_CACHE", str(tmp_path / "cache"))
    root = tmp_path / "rig"
    write_obj(root / "neutral.obj", GRID)
    for k, name in enumerate(["jawOpen", "mouthSmile_L", "mouthSmile_R"]):
        v = GRID.copy()
        v[k + 3, 2] += 0.5 * (k + 1)  # one vertex moves per shape
        write_obj(root / "expressions" / f"{name}.obj", v)
    ident = GRID * 1.1
    write_obj(root / "identities" / "identity000.obj", ident)
    (root / "landmarks.json").write_text(json.dumps({"multi_pie_68": [i % 9 for i in range(68)], "units": "cm"}))
    return root


def test_reader_small_folder(folder):
    rig = load_rig_folder(folder)
    assert rig.name == "rig" and rig.units == "mm"
    assert rig.shape_names == ["jawOpen", "mouthSmile_L", "mouthSmile_R"]
    assert rig.faces.shape == (8, 3)  # quads triangulated
    np.testing.assert_allclose(rig.neutral, GRID * 10)  # cm -> mm
    assert rig.shape_deltas.shape == (3, 9, 3)
    for k in range(3):  # delta = expression - neutral, in mm, only on the moved vertex
        moved = np.flatnonzero(np.abs(rig.shape_deltas[k]).sum(1))
        assert moved.tolist() == [k + 3]
        assert rig.shape_deltas[k, k + 3, 2] == pytest.approx(5.0 * (k + 1))
    np.testing.assert_allclose(rig.identity_basis[0], GRID * 0.1 * 10, atol=1e-5)
    assert rig.landmarks.shape == (68,) and rig.landmarks.max() == 8
    # the units argument overrides the file's
    assert load_rig_folder(folder, units="m", use_cache=False).neutral.max() == pytest.approx(2000.0)


def test_cache_hit_and_invalidation(folder):
    a = load_rig_folder(folder)
    assert len(list((Path(os.environ["FACEMOTION_CACHE"]) / "rigs").glob("*.npz"))) == 1
    b = load_rig_folder(folder)
    np.testing.assert_array_equal(a.shape_deltas, b.shape_deltas)
    assert a.shape_names == b.shape_names
    time.sleep(0.01)
    v = GRID.copy()
    v[0, 2] = 3.0
    write_obj(folder / "expressions" / "jawOpen.obj", v)  # edited file -> new key, new parse
    c = load_rig_folder(folder)
    assert c.shape_deltas[0, 0, 2] == pytest.approx(30.0)


def test_errors(folder, tmp_path):
    with pytest.raises(RigError, match="jawOpen.obj has 8 vertices"):
        write_obj(folder / "expressions" / "jawOpen.obj", GRID[:8], faces=[[0, 1, 4, 3]])
        load_rig_folder(folder)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(RigError, match="no neutral.obj"):
        load_rig_folder(empty)
    nolm = tmp_path / "nolm"
    write_obj(nolm / "neutral.obj", GRID)
    write_obj(nolm / "expressions" / "jawOpen.obj", GRID)
    with pytest.raises(RigError, match="no landmarks"):
        load_rig_folder(nolm)
    (nolm / "landmarks.txt").write_text(" ".join(str(i % 9) for i in range(68)))
    with pytest.raises(RigError, match="units"):
        load_rig_folder(nolm)
    assert load_rig_folder(nolm, units="mm").landmarks.shape == (68,)
    assert issubclass(RigError, FaceMotionError)
    with pytest.raises(RigError, match="does not exist"):
        load_rig_folder(tmp_path / "nowhere")


def test_ict_missing_is_clear(monkeypatch, tmp_path):
    monkeypatch.setenv("FACEMOTION_ICT", str(tmp_path / "absent"))
    assert ict_folder() == tmp_path / "absent"
    with pytest.raises(RigError, match="ICT-FaceKit not found"):
        load_ict_rig()


def test_recipe_tables():
    assert COMA_LABELS[0] == EMOTION_LABELS[0] == "neutral"
    assert len(COMA_LABELS) == 13 and len(EMOTION_LABELS) == 7
    assert list(COMA_RECIPES) == COMA_LABELS and list(EMOTION_RECIPES) == EMOTION_LABELS
    assert COMA_RECIPES["neutral"] == {} and EMOTION_RECIPES["neutral"] == {}
    assert mirror(COMA_RECIPES["mouth_side"]) == {"mouthRight": 0.9, "jawRight": 0.3}


def test_recipe_weights_skip_and_warn(folder):
    rig = load_rig_folder(folder)
    with pytest.warns(UserWarning, match="no shape 'cheekSquint'"):
        w = recipe_weights(rig, {"mouthSmile": 0.8, "cheekSquint": 0.5, "jawOpen": 0.2})
    np.testing.assert_allclose(w, [0.2, 0.8, 0.8])  # sides expanded, the missing shape skipped


@needs_ict
def test_ict_rig_and_recipes():
    t = time.perf_counter()
    rig = load_ict_rig()
    assert time.perf_counter() - t < 30
    assert isinstance(rig, Rig) and rig.units == "mm"
    assert rig.neutral.shape == (11248, 3) and rig.shape_deltas.shape == (53, 11248, 3)
    assert rig.identity_basis.shape == (100, 11248, 3)
    assert rig.faces.shape[1] == 3 and rig.faces.max() < 11248
    height = np.ptp(rig.neutral[:, 1])
    assert 150 < height < 500  # a head in millimetres (ICT is stored in cm)
    for table in (COMA_RECIPES, EMOTION_RECIPES):
        for label, recipe in table.items():
            expanded = expand(rig, recipe)  # raises no warning: every name exists on ICT
            assert len(expanded) >= len(recipe)
            disp = np.linalg.norm(rig.expression_deltas(recipe_weights(rig, recipe)), axis=1).max()
            assert (disp == 0) == (label == "neutral"), label
            assert disp < 60, label
