"""A models folder is user input (issue 11, D5-D9): names, schema, hashes, ONNX contracts, external data.

Each damaged folder must give a one-line ModelError, from the API and from both ``facemotion generate``
and ``facemotion info`` (exit 2), and nothing outside the folder may be opened.
"""

from __future__ import annotations

import hashlib
import json
import re
import shutil
import sys

import numpy as np
import onnx
import pytest
from facemotion_runtime import cli
from facemotion_runtime.errors import ModelError
from facemotion_runtime.models import MANIFEST, ModelBundle
from onnx import helper

from export.manifest import write_manifest


@pytest.fixture
def models(models, tmp_path):
    """A writable copy of the conftest's stand-in models (these tests tamper with the bundle)."""
    return shutil.copytree(models, tmp_path / "models")


def _manifest(models):
    return json.loads((models / MANIFEST).read_text())


def _write(models, manifest):
    (models / MANIFEST).write_text(json.dumps(manifest))


def run_cli(capsys, *args) -> tuple[int, str, str]:
    try:
        code = cli.main([str(a) for a in args])
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


PROGRESS = re.compile(r"\d+/\d+ \[")  # a tqdm progress line (the output layer's), not a message


def assert_cli_refuses(capsys, models, tmp_path, *needles):
    for cmd in (["info"], ["generate", "--sequence", "neutral,eyebrow", "--frames", 3, "--out", tmp_path / "o.npz"]):
        code, _, err = run_cli(capsys, *cmd, "--models", models)
        lines = [ln for ln in re.split(r"[\r\n]", err) if ln.strip() and not PROGRESS.search(ln)]
        assert code == 2 and len(lines) == 1 and lines[0].startswith("facemotion: error: "), (cmd, err)
        for n in needles:
            assert n in lines[0], (cmd, lines[0])
    assert not (tmp_path / "o.npz").exists()


class OpenLog:
    """Paths opened by this process while active (Python's audit hook sees builtins.open, io.open_code)."""

    def __init__(self):
        self.paths: list[str] = []
        self.active = False
        sys.addaudithook(self._hook)

    def _hook(self, event, args):
        if self.active and event == "open" and isinstance(args[0], (str, bytes)):
            self.paths.append(args[0] if isinstance(args[0], str) else args[0].decode(errors="replace"))

    def __enter__(self):
        self.paths.clear()
        self.active = True
        return self

    def __exit__(self, *exc):
        self.active = False


OPENS = OpenLog()


# ---------------------------------------------------------------------------------------------- D5
@pytest.mark.parametrize("spelling", ["absolute", "dotdot", "link"])
def test_manifest_may_only_name_files_inside_the_folder(models, tmp_path, capsys, spelling):
    outside = tmp_path / "outside.onnx"
    shutil.copy(models / "decoder.onnx", outside)  # right hash and size: only its place is wrong
    m = _manifest(models)
    name = {"absolute": str(outside), "dotdot": "../outside.onnx", "link": "extra.onnx"}[spelling]
    if spelling == "link":
        (models / "extra.onnx").symlink_to(outside)
    m["files"][name] = dict(m["files"]["decoder.onnx"])
    _write(models, m)
    with OPENS, pytest.raises(ModelError, match="plain file names|outside the folder"):
        ModelBundle.load(models)
    assert not [p for p in OPENS.paths if "outside" in p], OPENS.paths
    assert_cli_refuses(capsys, models, tmp_path)


def test_file_is_hashed_on_the_bytes_that_are_parsed(models):
    """A decoder swapped after the load-time check is refused when its session opens, never run."""
    b = ModelBundle.load(models, threads=1)
    model = onnx.load(str(models / "decoder.onnx"))
    w = model.graph.initializer[-1]
    arr = onnx.numpy_helper.to_array(w) * 3.0
    w.CopyFrom(onnx.numpy_helper.from_array(arr.astype(np.float32), w.name))
    onnx.save(model, str(models / "decoder.onnx"))  # same metadata, other weights
    with pytest.raises(ModelError, match="decoder.onnx (does not match its sha256|is truncated)"):
        b.decoder.run(None, {"landmark_displacement": np.zeros((1, 68, 3), np.float32)})


# ---------------------------------------------------------------------------------------------- D6
def _set_meta(key, value, file="generator.onnx"):
    def damage(m):
        m["files"][file]["metadata"][key] = value
    return damage


MALFORMED = {
    "files-a-string": lambda m: m.__setitem__("files", "generator.onnx decoder.onnx face.ply"),
    "entry-not-object": lambda m: m["files"].__setitem__("face.ply", ["sha256", "bytes"]),
    "bytes-many": lambda m: m["files"]["face.ply"].__setitem__("bytes", "many"),
    "metadata-not-string": _set_meta("frames", 30),
    "labels-not-list": _set_meta("labels", "5"),
    "landmarks-not-integer": _set_meta("landmarks", json.dumps([i + 0.5 for i in range(68)]), "decoder.onnx"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_manifest_gives_model_error(models, tmp_path, capsys, case):
    m = _manifest(models)
    MALFORMED[case](m)
    _write(models, m)
    with pytest.raises(ModelError):
        ModelBundle.load(models)
    assert_cli_refuses(capsys, models, tmp_path)


# ------------------------------------------------------------------------------------------ D7, D8
def _edit_decoder(models, edit):
    """Apply ``edit`` to decoder.onnx's graph and re-hash the folder (a consistent but wrong model)."""
    model = onnx.load(str(models / "decoder.onnx"))
    edit(model.graph)
    onnx.save(model, str(models / "decoder.onnx"))
    write_manifest(models)


def _rename_input(g):
    for node in g.node:
        node.input[:] = ["x" if i == "landmark_displacement" else i for i in node.input]
    g.input[0].name = "x"


def _output_through(g, make_nodes):
    out = g.output[0]
    for node in g.node:
        node.output[:] = ["raw" if o == out.name else o for o in node.output]
    g.node.extend(make_nodes("raw", out.name))


def _fewer_vertices(g):  # output (B, 100, 3), declared so
    _output_through(g, lambda i, o: [
        helper.make_node("Constant", [], ["s0"], value=helper.make_tensor("a", onnx.TensorProto.INT64, [1], [0])),
        helper.make_node("Constant", [], ["s1"], value=helper.make_tensor("b", onnx.TensorProto.INT64, [1], [100])),
        helper.make_node("Constant", [], ["ax"], value=helper.make_tensor("c", onnx.TensorProto.INT64, [1], [1])),
        helper.make_node("Slice", [i, "s0", "s1", "ax"], [o])])
    g.output[0].type.tensor_type.shape.dim[1].dim_value = 100


def _fewer_vertices_undeclared(g):  # output (B, 100, 3) at run time, declared (batch, ?, 3)
    _fewer_vertices(g)
    g.output[0].type.tensor_type.shape.dim[1].dim_param = "n"


def _fails_at_run_time(g):  # Gather of vertex 10**6: every shape is the contract's, the run fails
    _output_through(g, lambda i, o: [
        helper.make_node("Constant", [], ["far"],
                         value=helper.make_tensor("f", onnx.TensorProto.INT64, [162], [10**6] * 162)),
        helper.make_node("Gather", [i, "far"], [o], axis=1)])


def _double_input(g):
    g.input[0].type.tensor_type.elem_type = onnx.TensorProto.DOUBLE
    _output_through(g, lambda i, o: [helper.make_node("Identity", [i], [o])])
    g.node.insert(0, helper.make_node("Cast", ["landmark_displacement"], ["ld32"], to=onnx.TensorProto.FLOAT))
    for node in g.node[1:]:
        node.input[:] = ["ld32" if x == "landmark_displacement" else x for x in node.input]


DECODER_DAMAGE = {
    "input-renamed": (_rename_input, "inputs"),
    "output-shape-declared": (_fewer_vertices, "displacement"),
    "output-shape-at-run-time": (_fewer_vertices_undeclared, "shape"),
    "run-time-error": (_fails_at_run_time, "onnxruntime"),
    "input-dtype": (_double_input, r"is tensor\(double\)"),
}


@pytest.mark.parametrize("case", sorted(DECODER_DAMAGE))
def test_decoder_against_its_contract(models, tmp_path, capsys, case):
    edit, needle = DECODER_DAMAGE[case]
    _edit_decoder(models, edit)
    b = ModelBundle.load(models, threads=1)
    with pytest.raises(ModelError, match=needle):
        b.open()
        b.decoder.run(None, {"landmark_displacement": np.zeros((2, 68, 3), np.float32)})
    assert_cli_refuses(capsys, models, tmp_path, "decoder.onnx")


def test_info_compares_onnx_metadata_with_the_manifest(models, tmp_path, capsys):
    m = _manifest(models)
    m["files"]["generator.onnx"]["metadata"]["training_command"] = '"edited"'
    _write(models, m)
    assert_cli_refuses(capsys, models, tmp_path, "metadata does not match")


def test_info_on_good_models_opens_both_sessions(models, capsys):
    code, out, err = run_cli(capsys, "info", "--models", models, "--threads", 1)
    assert code in (0, None) and err == "" and out.count(" ok") == 3 and "13 labels" in out


# ---------------------------------------------------------------------------------------------- D9
def test_external_data_is_refused(models, tmp_path, capsys):
    model = onnx.load(str(models / "decoder.onnx"))
    onnx.save_model(model, str(models / "decoder.onnx"), save_as_external_data=True,
                    all_tensors_to_one_file=True, location="weights.bin", size_threshold=0)
    write_manifest(models)  # lists the .onnx files: weights.bin is outside the sha256 check
    assert "weights.bin" not in _manifest(models)["files"]
    b = ModelBundle.load(models, threads=1)
    with pytest.raises(ModelError, match="external data"):
        b.open()
    assert_cli_refuses(capsys, models, tmp_path, "decoder.onnx", "external data")


def test_external_data_scan_finds_every_external_tensor(models):
    from facemotion_runtime.onnx_scan import external_tensors

    model = onnx.load(str(models / "decoder.onnx"))
    names = sorted(t.name for t in model.graph.initializer)
    assert external_tensors((models / "decoder.onnx").read_bytes()) == []
    onnx.save_model(model, str(models / "ext.onnx"), save_as_external_data=True, location="w.bin",
                    size_threshold=0)
    assert sorted(external_tensors((models / "ext.onnx").read_bytes())) == names
    with pytest.raises(ValueError):
        external_tensors(b"\x0a\xff\xff\xff\xff\x0f")  # a length past the end


def test_manifest_hashes_are_sha256_of_the_files(models):
    for name, entry in _manifest(models)["files"].items():
        assert entry["sha256"] == hashlib.sha256((models / name).read_bytes()).hexdigest()
