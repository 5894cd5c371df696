"""The benchmark's faces by role, and each face's decoder also as the fused graph (:mod:`export.fused_graph`).

Roles: ``procedural`` (the project's procedural face, 5,094 vertices), ``ict`` (ICT-FaceKit, 11,248) and
``bundled`` (whatever models folder the runtime ships or ``$FACEMOTION_MODELS`` names). The procedural face
is the bundled one where the shipped decoder was trained on it, else an untrained S2D-Dec on it is built.
The ICT decoder is the trained S2D-Dec checkpoint of the ICT default bundle where it is on this machine
(:data:`ICT_CHECKPOINT`), else the untrained one of :mod:`benchmarks.bench_models` (timing does not depend
on the weights). Built files go to ``<cache>/bench/``, never into the repo.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from .bench_models import Face, ModelPair, Setup, decoder_kind, export_decoder_onnx, make_bundle


def bench_cache() -> Path:
    root = Path(os.environ.get("FACEMOTION_CACHE") or Path.home() / ".cache" / "facemotion")
    path = root / "bench"
    path.mkdir(parents=True, exist_ok=True)
    return path


ICT_CHECKPOINT = Path(os.environ.get("FACEMOTION_CACHE") or Path.home() / ".cache" / "facemotion") / \
    "default-models" / "seed0-ict-coma-emotions" / "s2d" / "best.pt"


def is_procedural(setup: Setup) -> bool:
    meta = json.loads((setup.models_dir / "manifest.json").read_text())["files"]["decoder.onnx"]["metadata"]
    return "procedural" in json.loads(meta.get("training_data", '""'))


def procedural_setup(generator_onnx: Path, gen_pair: ModelPair) -> Setup:
    """An untrained S2D-Dec on the procedural face, with a models folder for the API."""
    from training.data.procedural.face_rig import make_rig

    from .bench_models import decoder_pair

    rig = make_rig()
    face = Face("procedural", np.asarray(rig.neutral), np.asarray(rig.faces, np.int64),
                np.asarray(rig.landmarks, np.int64))
    dec = decoder_pair(face)
    return Setup(face, make_bundle("procedural", face, generator_onnx, dec.onnx_path), gen_pair, dec,
                 "untrained S2DDecoder on the procedural face (timing only), built in the cache")


def trained_ict_setup(setup: Setup) -> Setup:
    """``setup`` (the ICT face) with the trained ICT S2D-Dec where its checkpoint exists."""
    if not ICT_CHECKPOINT.is_file():
        return setup
    from training.s2d.checkpoint import decoder_from_checkpoint, load_checkpoint

    ckpt = load_checkpoint(ICT_CHECKPOINT)
    dec = decoder_from_checkpoint(ckpt).eval()
    if dec.num_vertices != setup.face.num_vertices:
        return setup
    digest = hashlib.sha256(ICT_CHECKPOINT.read_bytes()).hexdigest()[:12]
    path = bench_cache() / f"ict-trained-{digest}.onnx"
    face = Face(setup.face.name, np.asarray(ckpt["neutral"], np.float64), np.asarray(ckpt["faces"], np.int64),
                np.asarray(ckpt["landmarks"], np.int64))
    if not path.is_file():
        from export.fast_graph import FastS2D

        export_decoder_onnx(FastS2D(dec).eval(), face, path)
    models = make_bundle("ict-trained", face, setup.models_dir / "generator.onnx", path)
    return Setup(face, models, setup.generator, ModelPair(dec, path),
                 f"trained S2D-Dec of the ICT bundle ({ICT_CHECKPOINT}), FastS2D graph", fast_decoder=path)


#: the smaller S2D-Dec of docs/performance_small_model.md (issue 6): 3.3x fewer FLOPs than the shipped
#: (128, 64, 32, 32, 16), ~0.006-0.013 mm worse validation error trained on the same data for the same epochs
#: (0.1492 vs 0.1436 mm); used for the procedural face, whose S2D-Dec is untrained (timing only)
SMALL_CHANNELS = (64, 32, 16, 16, 8)
SMALL_ACCURACY = "docs/performance_small_model.md"


def small_decoder(setup: Setup):
    """An untrained ``S2DDecoder`` with :data:`SMALL_CHANNELS` on the setup's face (timing only), seed 0."""
    import torch

    from training.s2d.decoder import S2DDecoder
    from training.s2d.hierarchy import build_hierarchy

    hierarchy = build_hierarchy(setup.face.neutral, setup.face.faces)
    torch.manual_seed(0)
    return S2DDecoder(hierarchy, channels=SMALL_CHANNELS).eval()


def fused_decoder_onnx(setup: Setup, module=None) -> Path | None:
    """The setup's torch decoder (same weights; or ``module``, an ``S2DDecoder`` on the same face) as the fused
    graph, cached by the weights' digest."""
    module = setup.decoder.torch_module if module is None else module
    if decoder_kind(module) != "S2DDecoder":
        return None
    import torch
    from facemotion_runtime.mesh_io import faces_hash

    from export.export_decoder import export_fused_decoder
    from export.fused_graph import BLOCK, DECODE_CHUNK

    h = hashlib.sha256()
    for t in module.state_dict().values():
        h.update(t.detach().cpu().numpy().tobytes())
    h.update(f"constant-channel-vcb-sorted-last-{BLOCK}-{DECODE_CHUNK}".encode())  # the graph's settings: a new setting, a new file
    path = bench_cache() / f"fused-decoder-{h.hexdigest()[:12]}.onnx"
    if not path.is_file():
        with torch.no_grad():
            export_fused_decoder(module, path, num_vertices=setup.face.num_vertices,
                                 topology_hash=faces_hash(setup.face.faces, setup.face.num_vertices),
                                 landmarks=setup.face.landmarks, training_data="benchmark (fused graph)")
    return path


def fused_bundle(setup: Setup, fused: Path, name: str = "fused") -> Path:
    return make_bundle(f"{setup.face.name}-{name}", setup.face, setup.models_dir / "generator.onnx", fused)
