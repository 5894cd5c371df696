"""The preview renderer: images of ICT-FaceKit and of our rig, heat maps, landmarks, PNG/GIF/contact sheets."""

from __future__ import annotations

import json
import sys
import time

import numpy as np
import pytest
from facemotion_runtime import preview
from facemotion_runtime.errors import FaceMotionError, InputError

from training.data.procedural import make_rig


@pytest.fixture(scope="module")
def rig():
    return make_rig()


def _mask(img: np.ndarray) -> np.ndarray:
    return np.any(img < 250, axis=2)


def test_render_ict_neutral_fast(ict_dir):
    from facemotion_runtime.mesh_io import read_mesh

    mesh = read_mesh(ict_dir / "neutral.obj")
    lm = json.loads((ict_dir / "landmarks.json").read_text())["multi_pie_68"]
    preview.render(mesh.vertices, mesh.faces, size=(64, 64))
    t = time.process_time()
    img = preview.render(mesh.vertices * 10, mesh.faces, landmarks=lm)
    took = time.process_time() - t
    assert img.shape == (384, 384, 3) and img.dtype == np.uint8
    assert len(mesh.vertices) > 11000 and took < 1.5  # CPU seconds (~0.35 s on an idle core)
    cover = _mask(img).mean()
    assert 0.3 < cover < 0.9  # the camera fits the mesh
    assert np.all(img[:3, :3] == 255)  # background corner
    red = (img[..., 0] > 180) & (img[..., 1] < 80) & (img[..., 2] < 80)
    assert red.sum() > 68 * 4  # landmark dots


def test_views_and_symmetry(rig):
    imgs = {v: preview.render(rig.neutral, rig.faces, size=(160, 200), view=v) for v in preview.VIEWS}
    front = _mask(imgs["front"])
    assert imgs["front"].shape == (200, 160, 3)
    assert np.mean(front != front[:, ::-1]) < 0.02  # symmetric face, symmetric silhouette
    assert np.mean(_mask(imgs["side"]) != front) > 0.05
    shade = imgs["front"][front].mean(1)
    assert shade.std() > 15  # shaded, not flat
    with pytest.raises(InputError):
        preview.render(rig.neutral, rig.faces, view="top")


def test_heat_map_colours_follow_values(rig):
    x = rig.neutral[:, 0]
    img = preview.render(rig.neutral, rig.faces, size=(128, 128), colors=x, cmap="viridis").astype(float)
    m = _mask(img.astype(np.uint8))
    left, right = img[:, :50][m[:, :50]], img[:, 78:][m[:, 78:]]
    # viridis: low values (-x, image left) purple-blue, high values (+x, image right) yellow-green
    assert left[:, 2].mean() > left[:, 1].mean() and right[:, 1].mean() > right[:, 2].mean() + 40
    with pytest.raises(InputError):
        preview.render(rig.neutral, rig.faces, colors=x[:10])


def test_rejects_bad_meshes(rig):
    with pytest.raises(InputError):
        preview.render(rig.neutral[:, :2], rig.faces)
    bad = rig.neutral.copy()
    bad[0, 0] = np.nan
    with pytest.raises(InputError):
        preview.render(bad, rig.faces)
    with pytest.raises(InputError):
        preview.render(rig.neutral, rig.faces + len(rig.neutral))


def test_files(rig, tmp_path):
    from PIL import Image

    frames = rig.neutral + rig.expression_deltas(np.linspace(0, 1, 5)[:, None] * rig.weights({"jawOpen": 1.0}))
    png = preview.save_png(preview.render(frames[0], rig.faces, size=(96, 96)), tmp_path / "a.png")
    assert Image.open(png).size == (96, 96)
    gif = preview.save_gif(frames, rig.faces, tmp_path / "a.gif", fps=10, size=(64, 64))
    with Image.open(gif) as im:
        assert im.n_frames == 5 and im.info["duration"] == 100
    sheet = preview.contact_sheet(frames, rig.faces, tmp_path / "s.png", cols=3, step=1,
                                  labels=[f"f{i}" for i in range(5)], size=(80, 80))
    assert Image.open(sheet).size == (240, 2 * (80 + 18))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.gif", "a.png", "s.png"]  # no temporaries left


def test_jaw_open_renders_a_dark_mouth(rig):
    opened = rig.neutral + rig.expression_deltas(rig.weights({"jawOpen": 1.0}))
    a = preview.render(rig.neutral, rig.faces, size=(128, 128), supersample=1).astype(float)
    b = preview.render(opened, rig.faces, size=(128, 128), supersample=1,
                       fit=rig.neutral).astype(float)
    dark = lambda im: (im.mean(2) < 90).sum()  # noqa: E731
    assert dark(b) > dark(a) + 30  # the parted lips show the inside of the head


def test_missing_viz_extra_is_a_clear_error(monkeypatch, rig):
    monkeypatch.setitem(sys.modules, "PIL", None)
    with pytest.raises(FaceMotionError, match="viz extra"):
        preview.save_png(np.zeros((4, 4, 3), np.uint8), "never.png")
