"""The web page (web/, facemotion web): its model export, the site build and server, and the page itself in
headless Chromium against the numpy runtime on the same latent vectors and labels.

The browser tests skip (with the reason) only where Debian's chromium, node or web/node_modules are
missing; .ci/run installs all three, so they run in CI.
"""

from __future__ import annotations

import base64
import json
import urllib.request

import numpy as np
import pytest
from facemotion_runtime import compose
from facemotion_runtime.api import FaceMotion
from facemotion_runtime.arkit_files import read_arkit_csv, read_arkit_json
from facemotion_runtime.arkit_names import ARKIT_NAMES
from facemotion_runtime.arkit_rig import arkit_source
from facemotion_runtime.cli import main
from facemotion_runtime.errors import InputError, OutputError
from facemotion_runtime.web_export import web_arrays
from facemotion_runtime.web_graph import decode_graph_bytes
from facemotion_runtime.web_serve import serve_in_thread
from facemotion_runtime.web_site import SITE_MARKER, build_site, default_sources

from benchmarks import web_page

LANDMARK_TOL_MM, DENSE_TOL_MM = 1e-4, 1e-3


@pytest.fixture(scope="module")
def fm():
    return FaceMotion.load()


# ------------------------------------------------------------------------------------------ no browser
def test_exported_arrays_reproduce_the_runtime(fm):
    """web.bin's decoder and noise give what the numpy runtime computes."""
    meta, a = web_arrays(fm)
    assert meta["decoder"] == fm.decoder.kind == "linear" and meta["labels"] == fm.labels
    track, _ = fm.landmark_track(["neutral", "happy"], seed=3)
    ld = (track - fm.face.vertices[fm.landmark_indices]).astype(np.float32)
    coeff = ld.reshape(len(ld), -1) @ a["linear_map"]
    dense = fm.decode(ld)
    assert meta["landmark_fit"] and a["spread"].shape == (68, len(fm.face.vertices))
    spread = np.einsum("kv,tkc->tvc", a["spread"], ld).reshape(len(ld), -1)  # W x (the landmark fit)
    assert np.abs(coeff @ a["shapes"] + spread - dense.reshape(len(ld), -1)).max() < 1e-3
    assert np.abs(dense[:, fm.landmark_indices] - ld).max() < 1e-3  # the page's frames are landmark-exact too
    assert np.array_equal(a["noise"][7, :3], compose.noise(7, 3))  # numpy's draws: a seed's first rows
    assert np.array_equal(a["noise"][0, :1], compose.noise(0, 1))


@pytest.mark.parametrize("kind", ["linear", "rig"])
def test_exported_weight_system_gives_the_runtime_weights(kind):
    """weights = box QP(weights_gram, input @ weights_rhs), input per ``weights_from``: the runtime's weights."""
    from facemotion_runtime.arkit_solve import solve_box_qp

    fm = FaceMotion.load(decoder=kind)
    meta, a = web_arrays(fm)
    track, _ = fm.landmark_track(["neutral", "surprise", "angry"], seed=5)
    ld = (track - fm.face.vertices[fm.landmark_indices]).astype(np.float32)
    x = ld.reshape(len(ld), -1) @ a["linear_map"] if meta["weights_from"] == "coefficients" else ld.reshape(len(ld), -1)
    w = np.zeros((len(ld), 52))
    rhs = x.astype(np.float64) @ a["weights_rhs"]
    if "weights_rhs_landmarks" in a:  # the linear kind's landmark fit
        rhs = rhs + ld.reshape(len(ld), -1).astype(np.float64) @ a["weights_rhs_landmarks"]
    w[:, a["weights_free"]] = solve_box_qp(a["weights_gram"], rhs)
    assert meta["weights_from"] == ("landmarks" if kind == "rig" else "coefficients")
    assert np.abs(w - fm.blendshapes(ld)).max() < 1e-5
    if kind == "rig":
        assert "linear_map" not in a and np.abs(w.astype(np.float32) @ a["shapes"]
                                                - fm.decode(ld).reshape(len(ld), -1)).max() < 1e-3


def test_decode_graph_is_valid_onnx_and_computes_the_frames(fm):
    onnx = pytest.importorskip("onnx")
    import onnxruntime as ort

    _, a = web_arrays(fm)
    c = np.random.default_rng(0).normal(size=(5, 52)).astype(np.float32)
    x = np.random.default_rng(1).normal(size=(5, 68, 3)).astype(np.float32)
    feeds = {"coefficients": c, "shapes": a["shapes"], "neutral": a["neutral"].reshape(1, -1)}
    for fit in (False, True):  # without and with the landmark fit's spread (the shipped linear kind has one)
        data = decode_graph_bytes(*a["shapes"].shape, 68 if fit else None)
        onnx.checker.check_model(onnx.load_from_string(data), full_check=True)
        sess = ort.InferenceSession(data, providers=["CPUExecutionProvider"])
        extra = {"landmarks": np.ascontiguousarray(x.transpose(0, 2, 1)), "spread": a["spread"]} if fit else {}
        v = sess.run(None, feeds | extra)[0]
        ref = c @ a["shapes"] + a["neutral"].reshape(1, -1)
        if fit:
            ref = ref + np.einsum("kv,tkc->tvc", a["spread"], x).reshape(5, -1)
        assert v.shape == (5, a["shapes"].shape[1]) and np.abs(v - ref).max() < 1e-3


def _has_modules() -> bool:
    return (default_sources() / "node_modules" / "onnxruntime-web" / "dist").is_dir()


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    if not _has_modules():
        pytest.skip("web/node_modules is missing (npm ci --prefix web); .ci/run installs it")
    return build_site(tmp_path_factory.mktemp("web") / "site")


def test_site_holds_page_models_and_runtimes(site):
    for rel in ("index.html", "src/srvf.js", "models/web.json", "models/web.bin", "models/generator.onnx",
                "models/decode.onnx", "models/LICENSE-ICT-FaceKit.txt", "vendor/ort/ort-wasm-simd-threaded.wasm",
                "vendor/ort/ort.wasm.min.mjs", "vendor/three/three.module.js", "vendor/three/addons/loaders/GLTFLoader.js",
                SITE_MARKER):
        assert (site / rel).is_file(), rel
    html = (site / "index.html").read_text()
    assert "http" not in html.replace("http-equiv", "")  # everything is local: no CDN
    versions = json.loads((site / SITE_MARKER).read_text())["packages"]
    pinned = json.loads((default_sources() / "package.json").read_text())["dependencies"]
    assert versions == {k: pinned[k] for k in ("onnxruntime-web", "three")}


def test_build_refuses_a_folder_that_is_not_a_site(tmp_path, site):
    other = tmp_path / "docs"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match="not a facemotion site"):
        build_site(other)
    assert (other / "notes.txt").read_text() == "mine"
    with pytest.raises(InputError, match="sources"):
        build_site(tmp_path / "x", sources=tmp_path / "nowhere")
    (tmp_path / "bare").mkdir()
    (tmp_path / "bare" / "index.html").write_text("<html></html>")
    with pytest.raises(InputError, match="npm ci"):
        build_site(tmp_path / "x", sources=tmp_path / "bare")
    assert not (tmp_path / "x").exists()


def test_cli_web_builds_and_reports_errors_in_one_line(tmp_path, site, capsys):
    out = tmp_path / "site"
    assert main(["web", "--out", str(out)]) == 0
    assert (out / "models" / "web.json").is_file()
    assert main(["web", "--out", str(out)]) == 0  # an earlier site is replaced
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "a.txt").write_text("x")
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        main(["web", "--out", str(tmp_path / "mine")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a facemotion site" in err[0]


def test_server_sends_cross_origin_isolation_headers(site):
    server = serve_in_thread(site)
    try:
        base = f"http://127.0.0.1:{server.server_address[1]}/"
        with urllib.request.urlopen(base + "index.html") as r:
            assert r.headers["Cross-Origin-Opener-Policy"] == "same-origin"
            assert r.headers["Cross-Origin-Embedder-Policy"] == "require-corp"
        with urllib.request.urlopen(base + "vendor/ort/ort-wasm-simd-threaded.wasm") as r:
            assert r.headers["Content-Type"] == "application/wasm"
        with urllib.request.urlopen(base + "vendor/ort/ort.wasm.min.mjs") as r:
            assert r.headers["Content-Type"].startswith("text/javascript")
    finally:
        server.shutdown()
        server.server_close()


# ------------------------------------------------------------------------------------------ in Chromium
@pytest.fixture(scope="module")
def page(fm, site, tmp_path_factory):
    why = web_page.missing_tools()
    if why:
        pytest.skip(f"cannot run the page in a browser here: {why}")
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from _character import build_character

    work = tmp_path_factory.mktemp("page")
    # the face's ARKit shapes under ICT-style names (eyeBlink_L; browInnerUp for the paired ones)
    names = [src[0] if len(src) == 1 else n for n, src in ((n, arkit_source(n)) for n in ARKIT_NAMES)]
    character = build_character(work / "avatar.glb", fm.face.vertices, fm.face.faces, names, fm.decoder.rig.deltas)
    job, z = web_page.parity_job(fm)
    (work / "shots").mkdir()
    job.update(timing_runs=3, motions=web_page.motions_job(fm, z), seed_check=0, js_parity=True,
               shots_dir=str(work / "shots"), shot_frames=[0, 20], character=str(character), character_frame=20)
    result = web_page.run_page(job, work, site=site)
    return result, web_page.python_reference(fm, z), z


def test_page_loads_without_console_errors_cross_origin_isolated(page):
    result, _, _ = page
    assert result["errors"] == []
    assert result["crossOriginIsolated"] is True and "WASM threads" in result["threads"]


def test_page_matches_python_on_the_same_noise(fm, page):
    """neutral -> mouth_open: landmark tracks within 1e-4 mm, dense frames within 1e-3 mm, weights 1e-4."""
    result, ref, _ = page
    for key in ("generated", "generated_js"):  # decode.onnx and the JavaScript product
        got = web_page.compare(web_page.page_arrays(result[key], len(fm.face.vertices)), ref)
        assert got["landmark_max_abs_mm"] < LANDMARK_TOL_MM, (key, got)
        assert got["dense_max_abs_mm"] < DENSE_TOL_MM, (key, got)
        assert got["weights_max_abs"] < 1e-4, (key, got)
    moved = np.abs(ref["track"] - ref["track"][0]).max()
    assert moved > 1.0  # the transition moves the mouth (mm): the bounds above are not vacuous


def test_srvf_port_alone_matches_numpy(fm, page):
    """Python's generator outputs through srvf.js: the port itself agrees to float64 rounding."""
    result, _, z = page
    ref = web_page.port_reference(fm, z)
    track = np.frombuffer(base64.b64decode(result["port_track"])).reshape(ref.shape)
    assert np.abs(track - ref).max() < 1e-9


def test_page_seed_draws_numpys_noise(page):
    result, ref, _ = page
    assert result["seeded"]["numpyNoise"] is True
    track = np.frombuffer(base64.b64decode(result["seeded"]["track"])).reshape(ref["track"].shape)
    assert np.abs(track - ref["track"]).max() < LANDMARK_TOL_MM


def test_two_frames_render_differently_and_not_blank(page):
    from PIL import Image

    result, _, _ = page
    a, b = (np.asarray(Image.open(p).convert("L"), np.float64) for p in result["shots"])
    assert a.shape == b.shape and a.std() > 10 and b.std() > 10  # a face, not a flat background
    assert np.abs(a - b).mean() > 0.2 and (np.abs(a - b) > 30).sum() > 100  # the mouth moved


def test_page_downloads_parse_as_the_runtime_files(page, tmp_path):
    result, ref, _ = page
    (tmp_path / "w.json").write_text(result["generated"]["json"])
    (tmp_path / "w.csv").write_text(result["generated"]["csv"])
    wj, fps = read_arkit_json(tmp_path / "w.json")
    wc, times = read_arkit_csv(tmp_path / "w.csv")
    assert fps == 30.0 and np.allclose(times, np.arange(len(wc)) / 30.0, atol=1e-6)
    assert np.abs(wj - ref["weights"]).max() < 1e-4 and np.abs(wc - ref["weights"]).max() < 1e-4


def test_page_glb_reads_back_as_the_frames(fm, page, tmp_path):
    """The page's GLB (52 ARKit shapes + weights animation, metres): with the linear kind's landmark fit, the
    ARKit shapes driven by the page's ARKit weights (as the runtime's arkit-glb), else the decoder's own frames."""
    from facemotion_runtime.gltf_read import read_glb

    result, _, _ = page
    path = tmp_path / "page.glb"
    path.write_bytes(base64.b64decode(result["generated"]["glb"]))
    glb = read_glb(path)
    page = web_page.page_arrays(result["generated"], len(fm.face.vertices))
    frames = glb.frames() * 1e3
    rig = fm.decoder.rig
    expected = rig.evaluate(page["weights"].astype(np.float32)) + fm.face.vertices.astype(np.float32)
    assert frames.shape == page["vertices"].shape == expected.shape
    assert np.abs(frames - expected).max() < 1e-3
    assert np.allclose(glb.times[:-1], np.arange(len(frames)) / 30.0, atol=1e-6)


def test_page_glb_passes_khronos_validator(page, tmp_path):
    from test_gltf import _validate  # skips, with the reason, without node or gltf-validator

    result, _, _ = page
    path = tmp_path / "page.glb"
    path.write_bytes(base64.b64decode(result["generated"]["glb"]))
    issues = _validate(path)
    assert issues["numErrors"] == 0, issues["messages"]


def test_page_drives_an_arkit_character_as_retarget_does(page):
    from facemotion_runtime.retarget import match_target

    result, ref, _ = page
    ch = result["character"]
    assert ch["matched"] > 40
    frame = ref["weights"][20]
    checked = 0
    for mesh in ch["meshes"]:
        for name, value in mesh.items():
            idx = match_target(name)
            if not idx:  # not an ARKit name (customSneer, bulge): left at the file's own weight
                continue
            want = float(np.mean(frame[list(idx)]))
            assert abs(value - want) < 1e-4, (name, value, want)
            checked += bool(idx) and want > 1e-3
    assert checked > 5  # some targets are really driven at that frame


def test_page_transition_time_is_measured(page):
    result, _, _ = page
    for decode in ("onnx", "js"):
        t = result["timings_ms"][decode]["total"]
        assert len(t) == 3 and all(0 < x < 60_000 for x in t)


def test_page_runs_single_threaded_without_isolation(fm, site, tmp_path):
    """Served without COOP/COEP (a plain static host) the page says so and still computes the same frames."""
    why = web_page.missing_tools()
    if why:
        pytest.skip(f"cannot run the page in a browser here: {why}")
    job, z = web_page.parity_job(fm)
    job["timing_runs"] = 0
    result = web_page.run_page(job, tmp_path, site=site, isolated=False)
    assert result["errors"] == []
    assert result["crossOriginIsolated"] is False and "single thread" in result["threads"]
    got = web_page.compare(web_page.page_arrays(result["generated"], len(fm.face.vertices)),
                           web_page.python_reference(fm, z))
    assert got["landmark_max_abs_mm"] < LANDMARK_TOL_MM and got["dense_max_abs_mm"] < DENSE_TOL_MM


def test_page_chains_transitions_as_python_does(fm, site, tmp_path):
    """Three transitions through non-neutral labels: the port's apex correction and neutral anchor match compose."""
    why = web_page.missing_tools()
    if why:
        pytest.skip(f"cannot run the page in a browser here: {why}")
    labels = ["neutral", "mouth_open", "high_smile", "neutral"]
    job, z = web_page.parity_job(fm, seed=2, labels=labels)
    job.update(motions=web_page.motions_job(fm, z, labels=labels))
    result = web_page.run_page(job, tmp_path, site=site)
    ref = web_page.port_reference(fm, z, labels=labels)
    track = np.frombuffer(base64.b64decode(result["port_track"])).reshape(ref.shape)
    assert ref.shape[0] == 3 * 29 + 1 and np.abs(track - ref).max() < 1e-9
    diff = web_page.compare(web_page.page_arrays(result["generated"], len(fm.face.vertices)),
                            web_page.python_reference(fm, z, labels=labels))
    assert diff["landmark_max_abs_mm"] < LANDMARK_TOL_MM and diff["dense_max_abs_mm"] < DENSE_TOL_MM, diff
