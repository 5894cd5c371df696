"""Every ```python block of README.md runs, as written, on the bundled models.

Each block is executed in a fresh namespace with a temporary working directory. What a snippet leaves to
the reader is supplied here, so a new snippet only needs an entry when it names something new:

* :data:`NAMES`: free variables (``source_landmark_track``, ``my_68_indices``) -> a builder of a stand-in;
* :data:`INPUT_FILES`: relative input files (``my_neutral.obj``) -> a builder that writes them;
* :data:`DATA_PATHS`: absolute data paths (``/data/COMA``) -> a tiny stand-in in the temporary folder; the
  snippet's string literal is replaced by the stand-in's path before it runs.

A snippet naming an absolute path with no stand-in fails :func:`test_every_absolute_path_has_a_stand_in`.
After a block runs, every relative file or folder it names (a string literal with a path suffix or a
trailing slash) that was not an input must exist: a snippet that says it writes ``out.glb`` writes it.
"""

from __future__ import annotations

import ast
import functools
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO

README = REPO / "README.md"
_FENCE = re.compile(r"^```python\n(.*?)^```", re.S | re.M)
_PATHLIKE = re.compile(r"^[\w.\-]+(/[\w.\-]*)*$")


def python_blocks(text: str) -> list[tuple[int, str]]:
    """(line number of the fence, code) of every ```python block."""
    return [(text[:m.start()].count("\n") + 1, m.group(1)) for m in _FENCE.finditer(text)]


def string_literals(code: str) -> list[str]:
    return [n.value for n in ast.walk(ast.parse(code)) if isinstance(n, ast.Constant) and isinstance(n.value, str)]


def _bundled():
    from facemotion_runtime import FaceMotion

    return FaceMotion.load(threads=1)


@functools.cache
def _coma_standin(tmp: Path) -> tuple[Path, np.ndarray]:
    """A tiny CoMA layout (2 subjects x 2 expressions x 3 frames, 642 vertices, metres) and its landmarks."""
    from training.data.synth.coma_layout import write_coma_layout
    from training.toy import toy_data

    data = toy_data(subjects=2, labels=2, frames=3, subdivisions=3)
    return write_coma_layout(data, tmp / "COMA", units="m", progress=False), np.asarray(data.landmarks)


def _write_face(name: str, scale: float = 1.0) -> Callable[[Path], None]:
    def write(tmp: Path) -> None:
        from facemotion_runtime.mesh_io import write_mesh

        face = _bundled().face
        write_mesh(tmp / name, face.vertices * scale, face.faces)

    return write


def _write_head(tmp: Path) -> None:
    """A head of another topology, in cm (the bundled face subdivided), and its 68 landmark indices."""
    import json

    import trimesh
    from facemotion_runtime.mesh_io import write_mesh

    fm = _bundled()
    v, f = trimesh.remesh.subdivide(fm.face.vertices, fm.face.faces)  # keeps the face's vertex ids first
    write_mesh(tmp / "my_head.obj", np.asarray(v) / 10.0, f)
    (tmp / "my_landmarks.json").write_text(json.dumps(fm.landmark_indices.tolist()))


NAMES: dict[str, Callable[[Path], object]] = {
    # a (T, 68, 3) mm landmark track: a generated one of the bundled face
    "source_landmark_track": lambda tmp: _bundled().landmark_track(["neutral", "high_smile"], seed=0)[0],
    "my_68_indices": lambda tmp: _coma_standin(tmp)[1],
}
def _write_character(name: str) -> Callable[[Path], None]:
    """A character .glb with the 52 ARKit shapes as named morph targets (the bundled face's)."""
    def write(tmp: Path) -> None:
        _bundled().generate_to(tmp / name, ["neutral", "happy"], frames=3, format="arkit-glb")

    return write


INPUT_FILES: dict[str, Callable[[Path], None]] = {
    "avatar.glb": _write_character("avatar.glb"),
    "my_neutral.obj": _write_face("my_neutral.obj"),
    "target_neutral.obj": _write_face("target_neutral.obj", scale=1.05),
    "my_head.obj": _write_head,
    "my_landmarks.json": _write_head,
}
DATA_PATHS: dict[str, Callable[[Path], Path]] = {
    "/data/COMA": lambda tmp: _coma_standin(tmp)[0],
    "/data/coma.npz": lambda tmp: tmp / "coma.npz",
}

BLOCKS = python_blocks(README.read_text())


def test_the_readme_has_python_snippets():
    assert len(BLOCKS) >= 2 and all(code.strip() for _, code in BLOCKS)


def test_every_absolute_path_has_a_stand_in():
    used = {s for _, code in BLOCKS for s in string_literals(code) if s.startswith("/")}
    assert used <= set(DATA_PATHS), f"add stand-ins to DATA_PATHS for {sorted(used - set(DATA_PATHS))}"


@pytest.mark.parametrize("line,code", BLOCKS, ids=[f"README.md:{line}" for line, _ in BLOCKS])
def test_readme_snippet_runs(line, code, tmp_path, monkeypatch):
    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)
    literals = string_literals(code)
    for name, write in INPUT_FILES.items():
        if name in literals:
            write(work)
    for path, make in DATA_PATHS.items():
        if path in literals:
            code = code.replace(repr(path), repr(str(make(tmp_path))))
            code = code.replace(f'"{path}"', repr(str(make(tmp_path))))
    free = {n.id for n in ast.walk(ast.parse(code)) if isinstance(n, ast.Name)}
    namespace = {"__name__": "__readme__"} | {k: make(tmp_path) for k, make in NAMES.items() if k in free}
    outputs = [s for s in literals if _PATHLIKE.match(s) and ("." in s or s.endswith("/"))
               and s not in INPUT_FILES and not s.startswith("/") and not (work / s).exists()]
    exec(compile(code, f"README.md:{line}", "exec"), namespace)  # noqa: S102 -- the README's own code
    missing = [s for s in outputs if not (work / s).exists()]
    assert not missing, f"README.md:{line} names {missing} but did not write them"
