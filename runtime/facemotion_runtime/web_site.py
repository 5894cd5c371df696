"""Assemble the web page into a static site: the page's sources, the models, onnxruntime-web and three.js.

The page's sources live in the repository's ``web/`` (``index.html``, ``src/*.js``, ``package.json``
pinning onnxruntime-web and three, with ``package-lock.json``); they are not part of the wheel. After
``npm ci`` in ``web/``, :func:`build_site` copies into ``out``:

* ``index.html``, ``style.css``, ``src/`` (the page);
* ``models/``: :func:`~.web_export.export_web_models` of the bundle (``web.json``, ``web.bin``,
  ``generator.onnx``) and the models' licence;
* ``vendor/ort/``: onnxruntime-web's WASM build (``ort.wasm.min.mjs``, ``ort-wasm-simd-threaded.mjs`` and
  ``.wasm``), ``vendor/three/``: three.js and the addons the page imports; nothing is fetched from a CDN
  at run time. The site is served by :mod:`.web_serve` (cross-origin isolation headers).

The whole site is written to a temporary folder and renamed into place; an existing ``out`` is replaced
only if it is an earlier site (it holds :data:`SITE_MARKER`).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from ._atomic import AtomicDir
from .errors import InputError, OutputError
from .web_export import export_web_models

SITE_MARKER = "facemotion-site.json"
PAGE_FILES = ("index.html", "style.css")
ORT_FILES = ("ort.wasm.min.mjs", "ort-wasm-simd-threaded.mjs", "ort-wasm-simd-threaded.wasm")
THREE_FILES = ("build/three.module.js", "build/three.core.js", "LICENSE",
               "examples/jsm/loaders/GLTFLoader.js", "examples/jsm/exporters/GLTFExporter.js",
               "examples/jsm/controls/OrbitControls.js", "examples/jsm/utils/BufferGeometryUtils.js",
               "examples/jsm/utils/SkeletonUtils.js")


def default_sources() -> Path:
    """The repository's ``web/`` folder beside this package's ``runtime/`` (a source checkout)."""
    return Path(__file__).resolve().parents[2] / "web"


def _sources(sources: str | os.PathLike | None) -> Path:
    src = Path(sources) if sources is not None else default_sources()
    if not (src / "index.html").is_file():
        raise InputError(f"the page's sources ({src}/index.html) are missing; run this from a facemotion source "
                         "checkout or pass --sources path/to/web")
    if not (src / "node_modules" / "onnxruntime-web" / "dist").is_dir():
        raise InputError(f"{src}/node_modules has no onnxruntime-web; install the page's packages first: "
                         f"npm ci --prefix {src}")
    return src


def _previous_site(target: Path) -> None:
    """Raise unless ``target`` may be replaced: an empty folder or an earlier site."""
    if target.is_dir() and not any(target.iterdir()):
        return
    if not (target / SITE_MARKER).is_file():
        raise OutputError(f"{target} exists and is not a facemotion site; pick a new or empty folder")


def _copy(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src, dst)


def build_site(out: str | os.PathLike, models_dir: str | os.PathLike | None = None, *,
               decoder: str | None = None, sources: str | os.PathLike | None = None) -> Path:
    """Write the static site into ``out`` (see the module notes); returns ``out``."""
    src = _sources(sources)
    out = Path(out)
    if os.path.lexists(out):
        _previous_site(out)  # before any work
    site = AtomicDir(out, _previous_site)
    try:
        tmp = site.tmp
        for name in PAGE_FILES:
            _copy(src / name, tmp / name)
        for js in sorted((src / "src").glob("*.js")):
            _copy(js, tmp / "src" / js.name)
        models = export_web_models(tmp / "models", models_dir, decoder=decoder)
        from .models import find_models_dir

        licence = find_models_dir(models_dir) / "LICENSE-ICT-FaceKit.txt"
        if licence.is_file():
            _copy(licence, models / licence.name)
        modules = src / "node_modules"
        missing = [n for n in ORT_FILES if not (modules / "onnxruntime-web" / "dist" / n).is_file()]
        missing += [n for n in THREE_FILES if not (modules / "three" / n).is_file()]
        if missing:
            raise InputError(f"{modules} lacks {', '.join(missing)}; reinstall the page's packages: npm ci --prefix {src}")
        for name in ORT_FILES:
            _copy(modules / "onnxruntime-web" / "dist" / name, tmp / "vendor" / "ort" / name)
        for name in THREE_FILES:
            _copy(modules / "three" / name, tmp / "vendor" / "three" / name.replace("examples/jsm/", "addons/")
                  .replace("build/", ""))
        versions = {p: json.loads((modules / p / "package.json").read_text())["version"]
                    for p in ("onnxruntime-web", "three")}
        (tmp / SITE_MARKER).write_text(json.dumps({"format": "facemotion-site-v1", "packages": versions}) + "\n")
    except BaseException:
        site.abort()
        raise
    return site.commit()
