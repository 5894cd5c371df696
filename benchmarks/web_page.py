"""The page in headless Chromium against the numpy runtime, on the same latent vectors and labels.

:func:`run_page` builds the site (:func:`facemotion_runtime.web_site.build_site`), serves it with the
cross-origin isolation headers (:mod:`facemotion_runtime.web_serve`), hands ``web/test/drive_page.mjs``
(node + playwright-core, Debian's ``/usr/bin/chromium``) the noise Python drew and reads back the page's
landmark track, dense frames, ARKit weights, screenshots and timings. :func:`python_reference` is the
same transition through :class:`~facemotion_runtime.FaceMotion`; :func:`compare` gives the largest
differences. The test (tests/test_web_page.py) and the benchmark (benchmarks/web.py) share these.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
from facemotion_runtime import compose
from facemotion_runtime.api import FaceMotion
from facemotion_runtime.web_serve import serve_in_thread
from facemotion_runtime.web_site import build_site, default_sources

REPO = Path(__file__).resolve().parents[1]
CHROMIUM = os.environ.get("FACEMOTION_CHROMIUM", "/usr/bin/chromium")
DRIVER = REPO / "web" / "test" / "drive_page.mjs"
LABELS = ["neutral", "mouth_open"]


def missing_tools() -> str | None:
    """Why the page cannot be driven here (None: chromium, node and web/node_modules are present)."""
    if not Path(CHROMIUM).is_file():
        return f"no Chromium at {CHROMIUM} (apt-get install -y chromium, or set FACEMOTION_CHROMIUM)"
    if shutil.which("node") is None:
        return "no node on PATH (apt-get install -y nodejs npm)"
    modules = default_sources() / "node_modules"
    for pkg in ("playwright-core", "onnxruntime-web", "three"):
        if not (modules / pkg / "package.json").is_file():
            return f"{modules}/{pkg} is missing (npm ci --prefix web)"
    return None


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a).tobytes()).decode()


def _array(text: str, dtype) -> np.ndarray:
    return np.frombuffer(base64.b64decode(text), dtype=dtype)


def python_reference(fm: FaceMotion, z: np.ndarray, labels=LABELS, frames: int = 30) -> dict:
    """Track (T, 68, 3), vertices (T, N, 3), ARKit weights (T, 52) of the numpy runtime on noise ``z``."""
    ids = fm._label_ids(labels)
    lm = fm.face.vertices[fm.landmark_indices]
    track = compose.compose(fm.generator, lm, ids, None, frames=frames, z=z, anchor_neutral=fm.anchor_neutral,
                            **fm._compose_args())
    frame_labels = compose.frame_labels(list(labels), frames)
    seq = next(fm._frames(track, fm.face, frame_labels, 30.0, len(track)))
    return {"track": track, "vertices": np.asarray(seq.vertices), "weights": np.asarray(seq.blendshapes)}


def run_page(job: dict, workdir: str | os.PathLike, site: Path | None = None, timeout: float = 600,
             isolated: bool = True) -> dict:
    """Build (unless ``site`` is given), serve (``isolated``: with the cross-origin isolation headers) and
    drive the page with ``job`` (see drive_page.mjs)."""
    work = Path(workdir)
    site = site or build_site(work / "site")
    server = serve_in_thread(site, isolated=isolated)
    try:
        job = {"chromium": CHROMIUM, "url": f"http://127.0.0.1:{server.server_address[1]}/index.html", **job}
        (work / "job.json").write_text(json.dumps(job))
        env = {**os.environ, "NODE_PATH": str(default_sources() / "node_modules")}
        proc = subprocess.run(["node", str(DRIVER), str(work / "job.json"), str(work / "result.json")],
                              cwd=str(default_sources()), env=env, capture_output=True, text=True, timeout=timeout)
        if not (work / "result.json").is_file():
            raise RuntimeError(f"the page driver failed ({proc.returncode}): {proc.stderr[-2000:]}")
        return json.loads((work / "result.json").read_text())
    finally:
        server.shutdown()
        server.server_close()


def page_arrays(generated: dict, num_vertices: int) -> dict:
    """The page's arrays of a driver result."""
    T = generated["T"]
    return {"track": _array(generated["track"], np.float64).reshape(T, -1, 3),
            "vertices": _array(generated["vertices"], np.float32).reshape(T, num_vertices, 3),
            "weights": _array(generated["weights"], np.float32).reshape(T, 52)}


def compare(page: dict, ref: dict) -> dict:
    """Largest absolute differences page - Python: landmarks and dense (mm), ARKit weights."""
    return {"landmark_max_abs_mm": float(np.abs(page["track"] - ref["track"]).max()),
            "dense_max_abs_mm": float(np.abs(page["vertices"].astype(np.float64) - ref["vertices"]).max()),
            "weights_max_abs": float(np.abs(page["weights"] - ref["weights"]).max())}


def parity_job(fm: FaceMotion, seed: int = 0, labels=LABELS, frames: int = 30) -> tuple[dict, np.ndarray]:
    """(the driver job, the noise (k, latent)) of ``labels`` with numpy's noise of ``seed``."""
    z = compose.noise(seed, len(labels) - 1, latent_dim=fm.bundle.generator_contract.latent_dim)
    return {"labels": list(labels), "frames": frames, "z_b64": _b64(z.astype("<f4"))}, z


def temp_workdir() -> tempfile.TemporaryDirectory:
    return tempfile.TemporaryDirectory(prefix="facemotion-web-")


def motions_job(fm: FaceMotion, z: np.ndarray, labels=LABELS, frames: int = 30) -> dict:
    """The ``motions`` entry of a job: Python's generator outputs on ``z``, for the port alone."""
    ids = fm._label_ids(labels)
    srvf, amp = fm.generator(np.asarray(z, np.float32), ids[:-1], ids[1:])
    return {"srvf_b64": _b64(np.asarray(srvf, "<f4")), "amps": [float(a) for a in np.asarray(amp, np.float32)],
            "samples": int(srvf.shape[1]), "frames": frames}


def port_reference(fm: FaceMotion, z: np.ndarray, labels=LABELS, frames: int = 30) -> np.ndarray:
    """The numpy track of Python's generator outputs on ``z`` (what the port alone must give)."""
    ids = fm._label_ids(labels)
    return compose.compose(fm.generator, fm.face.vertices[fm.landmark_indices], ids, None, frames=frames, z=z,
                           anchor_neutral=fm.anchor_neutral, **fm._compose_args())
