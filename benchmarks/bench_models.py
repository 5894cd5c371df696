"""Faces and model pairs (torch module + its ONNX export, same weights) for the benchmark.

Faces (millimetres): the bundled face (``models/face.ply`` with the shipped decoder's landmarks), the
ICT-FaceKit face (11,248 vertices, from ``../shared/data/ict-face``, cm x 10) and the ICT face subdivided
once with trimesh (new vertices appended, so landmark indices stay valid). Where the bundled models do
not exist yet, a ~5k-vertex stand-in face is the ICT face decimated with fast-simplification.

Decoders are ``training.s2d.decoder.S2DDecoder`` on the face's hierarchy, **untrained** (timing does not
depend on weight values), exported to ONNX with the runtime's contract; where that module does not exist
yet, :class:`SpiralDecoder` here stands in with the same structure (FC -> [up-sample gather, spiral
gather + Linear, ELU] per level -> spiral conv to xyz). The generator is ``training.gan`` 's
:class:`ExportGenerator` with the default (shipped) sizes. Everything built goes to
``<cache>/bench/<key>/`` (``$FACEMOTION_CACHE`` or ``~/.cache/facemotion``), never into the repo.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from training.cache import cache_root

REPO = Path(__file__).resolve().parents[1]
ICT = REPO.parent / "shared" / "data" / "ict-face"
STANDIN_CHANNELS = (64, 64, 32, 32, 16)  # coarsest -> finest level (stand-in decoder only)


@dataclass
class Face:
    """A template face: ``neutral`` (N, 3) mm, ``faces`` (F, 3), ``landmarks`` (68,) vertex indices."""

    name: str
    neutral: np.ndarray
    faces: np.ndarray
    landmarks: np.ndarray

    @property
    def num_vertices(self) -> int:
        return len(self.neutral)


def ict_face(subdivide: bool = False) -> Face:
    """The ICT-FaceKit face in mm (optionally subdivided once); raises FileNotFoundError if absent."""
    from facemotion_runtime.mesh_io import read_mesh

    if not (ICT / "neutral.obj").is_file():
        raise FileNotFoundError(f"ICT-FaceKit face not found at {ICT}")
    mesh = read_mesh(ICT / "neutral.obj")
    lms = np.asarray(json.loads((ICT / "landmarks.json").read_text())["multi_pie_68"], dtype=np.int64)
    v, f = mesh.vertices * 10.0, mesh.faces
    if subdivide:
        import trimesh

        v, f = trimesh.remesh.subdivide(v, f)
    return Face("ict-subdivided" if subdivide else "ict", np.asarray(v), np.asarray(f, dtype=np.int64), lms)


def standin_small_face(target: int = 5000) -> Face:
    """~``target`` vertices: the ICT face decimated (landmarks snapped to the nearest kept vertex)."""
    import fast_simplification

    ict = ict_face()
    ratio = 1.0 - target / ict.num_vertices
    v, f = fast_simplification.simplify(ict.neutral.astype(np.float32), ict.faces.astype(np.int32),
                                        target_reduction=ratio)
    d = np.linalg.norm(v[None, :, :] - ict.neutral[ict.landmarks][:, None, :], axis=-1)
    return Face("ict-decimated", np.asarray(v, np.float64), np.asarray(f, np.int64), d.argmin(1))


def bundled_face(models_dir: Path) -> Face:
    """The shipped face and its decoder's landmark indices."""
    from facemotion_runtime.mesh_io import read_mesh

    manifest = json.loads((models_dir / "manifest.json").read_text())
    meta = manifest["files"]["decoder.onnx"]["metadata"]
    mesh = read_mesh(models_dir / "face.ply")
    return Face("bundled", mesh.vertices, mesh.faces, np.asarray(json.loads(meta["landmarks"]), np.int64))


class SpiralDecoder(nn.Module):
    """Stand-in S2D-Dec: landmark displacement (B, 68, 3) -> vertex displacement (B, N, 3)."""

    def __init__(self, hierarchy, num_landmarks: int = 68, channels: tuple[int, ...] = STANDIN_CHANNELS):
        super().__init__()
        levels = hierarchy.levels
        ch = list(channels)[-(levels + 1):]
        self.coarse_n, self.c0 = hierarchy.sizes[levels], ch[0]
        self.fc = nn.Linear(num_landmarks * 3, self.coarse_n * ch[0])
        self.convs = nn.ModuleList()
        for i, lvl in enumerate(range(levels - 1, -1, -1)):
            self.register_buffer(f"up_idx{i}", torch.as_tensor(hierarchy.up_idx[lvl]).long())
            self.register_buffer(f"up_w{i}", torch.as_tensor(hierarchy.up_w[lvl]).float()[..., None])
            self.register_buffer(f"spiral{i}", torch.as_tensor(hierarchy.spirals[lvl]).long())
            self.convs.append(nn.Linear(hierarchy.spirals[lvl].shape[1] * ch[i], ch[i + 1]))
        self.register_buffer("spiral_out", torch.as_tensor(hierarchy.spirals[0]).long())
        self.out = nn.Linear(hierarchy.spirals[0].shape[1] * ch[-1], 3)
        self.levels = levels

    @staticmethod
    def _spiral(x: torch.Tensor, idx: torch.Tensor, lin: nn.Linear) -> torch.Tensor:
        b, n = x.shape[0], idx.shape[0]
        return lin(x[:, idx.reshape(-1)].reshape(b, n, -1))

    def forward(self, landmark_displacement: torch.Tensor) -> torch.Tensor:
        b = landmark_displacement.shape[0]
        x = self.fc(landmark_displacement.reshape(b, -1)).reshape(b, self.coarse_n, self.c0)
        for i in range(self.levels):
            idx, w = getattr(self, f"up_idx{i}"), getattr(self, f"up_w{i}")
            x = (x[:, idx.reshape(-1)].reshape(b, idx.shape[0], 3, -1) * w).sum(2)
            x = nn.functional.elu(self._spiral(x, getattr(self, f"spiral{i}"), self.convs[i]))
        return self._spiral(x, self.spiral_out, self.out)


def make_decoder(face: Face) -> nn.Module:
    """An untrained decoder for ``face``: the real S2DDecoder where it exists, else the stand-in."""
    from training.s2d.hierarchy import build_hierarchy

    hierarchy = build_hierarchy(face.neutral, face.faces)
    torch.manual_seed(0)
    try:
        from training.s2d.decoder import S2DDecoder
    except ImportError:
        return SpiralDecoder(hierarchy).eval()
    return S2DDecoder(hierarchy).eval()


def decoder_kind(module: nn.Module) -> str:
    return "S2DDecoder" if type(module).__name__ == "S2DDecoder" else "stand-in SpiralDecoder"


def make_generator(num_labels: int = 13) -> nn.Module:
    """An untrained ``ExportGenerator`` with the shipped sizes (ONNX contract ``(z, start, end)``)."""
    from facemotion_runtime.sphere import normalise_point

    from training.gan.models import ExportGenerator, Generator, ModelConfig

    torch.manual_seed(0)
    p = normalise_point(np.random.default_rng(0).standard_normal((29, 68, 3)))
    gen = Generator(ModelConfig(num_labels=num_labels), torch.as_tensor(p, dtype=torch.float32))
    return ExportGenerator(gen, 0.0, 0.3).eval()


def export_decoder_onnx(module: nn.Module, face: Face, path: Path) -> Path:
    from facemotion_runtime.mesh_io import faces_hash

    from export.export_decoder import export_decoder

    return export_decoder(module, path, num_vertices=face.num_vertices,
                          topology_hash=faces_hash(face.faces, face.num_vertices), landmarks=face.landmarks,
                          training_data="untrained (benchmark timing only)")


def export_generator_onnx(module: nn.Module, labels: list[str], path: Path) -> Path:
    from export.export_generator import export_generator

    protos = np.zeros((len(labels), 68, 3))
    return export_generator(module, path, labels=labels, prototypes=protos,
                            training_data="untrained (benchmark timing only)")


@dataclass
class ModelPair:
    """A torch module and the ONNX file exported from it (identical weights)."""

    torch_module: nn.Module
    onnx_path: Path


def decoder_pair(face: Face) -> ModelPair:
    """Build (or reuse from the cache) an untrained decoder for ``face`` and its ONNX export."""
    import hashlib

    from facemotion_runtime.mesh_io import faces_hash

    module = make_decoder(face)
    cfg = json.dumps(getattr(module, "config", lambda: {})(), sort_keys=True)
    key = (f"decoder-{decoder_kind(module).split()[-1]}-{faces_hash(face.faces, face.num_vertices)}-"
           f"{hashlib.sha256(cfg.encode()).hexdigest()[:8]}")
    path = cache_root("bench", create=True) / f"{key}.onnx"
    weights = cache_root("bench", create=True) / f"{key}.pt"
    if path.is_file() and weights.is_file():
        module.load_state_dict(torch.load(weights, weights_only=True))
    else:
        torch.save(module.state_dict(), weights)
        export_decoder_onnx(module, face, path)
    return ModelPair(module, path)


def generator_pair(labels: list[str]) -> ModelPair:
    module = make_generator(len(labels))
    path = cache_root("bench", create=True) / f"generator-{len(labels)}.onnx"
    if not path.is_file():
        export_generator_onnx(module, labels, path)
    return ModelPair(module, path)


def shipped_models() -> Path | None:
    """The shipped models folder (``$FACEMOTION_MODELS`` or the repo's ``models/``) if it has a manifest."""
    for d in ([Path(os.environ["FACEMOTION_MODELS"])] if os.environ.get("FACEMOTION_MODELS") else []) + [REPO / "models"]:
        if (d / "manifest.json").is_file():
            return d
    return None


def make_bundle(name: str, face: Face, generator_onnx: Path, decoder_onnx: Path) -> Path:
    """A models folder ``<cache>/bench/bundles/<name>`` (generator, decoder, face.ply, manifest)."""
    import shutil

    from export.export_decoder import write_face
    from export.manifest import write_manifest

    dest = cache_root("bench", create=True) / "bundles" / name
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(generator_onnx, dest / "generator.onnx")
    shutil.copyfile(decoder_onnx, dest / "decoder.onnx")
    write_face(dest / "face.ply", face.neutral, face.faces)
    write_manifest(dest, ["generator.onnx", "decoder.onnx", "face.ply"])
    return dest


COMA_LABELS = ["neutral", "bareteeth", "cheeks_in", "eyebrow", "high_smile", "lips_back", "lips_up",
               "mouth_down", "mouth_extreme", "mouth_middle", "mouth_open", "mouth_side", "mouth_up"]


@dataclass
class Setup:
    """One face to time: its models folder (for the API), torch modules + ONNX files (same weights)."""

    face: Face
    models_dir: Path
    generator: ModelPair
    decoder: ModelPair
    note: str
    fast_decoder: Path | None = None  # the same decoder weights as a FastS2D graph (export.fast_graph)


def setups(include_subdivided: bool = True, include_ict: bool = True) -> list[Setup]:
    """The faces of the benchmark: the bundled one (or a stand-in), ICT, ICT subdivided once."""
    shipped = shipped_models()
    if shipped is not None:
        face = bundled_face(shipped)
        labels = json.loads(json.loads((shipped / "manifest.json").read_text())["files"]["generator.onnx"]
                            ["metadata"]["labels"])
    else:
        face, labels = standin_small_face(), COMA_LABELS
    trained = trained_pairs(shipped) if shipped is not None else None
    gen = generator_pair(labels)
    dec = decoder_pair(face)
    out = []
    if trained is not None:
        out.append(Setup(face, shipped, trained[0], trained[1],
                         "shipped models (API and onnxruntime stages); torch baseline = the training checkpoints "
                         f"they were exported from ({trained[2]})"))
    elif shipped is not None:
        out.append(Setup(face, shipped, gen, dec, "shipped models (API); torch baseline and onnxruntime stages = "
                                                  "untrained modules of the same architecture and their ONNX export"))
    else:
        out.append(Setup(face, make_bundle("standin", face, gen.onnx_path, dec.onnx_path), gen, dec,
                         "STAND-IN: no shipped models yet; untrained generator + S2DDecoder on the ICT face "
                         "decimated to ~5k vertices"))
    gen_onnx = (shipped / "generator.onnx") if shipped is not None else gen.onnx_path
    faces = ([ict_face()] if include_ict else []) + ([ict_face(subdivide=True)] if include_subdivided else [])
    for f in faces:
        d = decoder_pair(f)
        out.append(Setup(f, make_bundle(f.name, f, gen_onnx, d.onnx_path), gen, d,
                         f"untrained S2DDecoder on the {f.name} hierarchy (timing only), built in the cache"))
    for st in out:
        st.fast_decoder = fast_decoder_onnx(st)
    return out


def fast_decoder_onnx(setup: Setup) -> Path | None:
    """Export the setup's torch decoder as a :class:`~export.fast_graph.FastS2D` graph (same weights)."""
    if decoder_kind(setup.decoder.torch_module) != "S2DDecoder":
        return None
    import hashlib

    from export.fast_graph import FastS2D

    digest = hashlib.sha256(setup.decoder.onnx_path.read_bytes()).hexdigest()[:12]
    path = cache_root("bench", create=True) / f"fast-decoder-{digest}.onnx"  # never next to a shipped model
    if not path.is_file():
        export_decoder_onnx(FastS2D(setup.decoder.torch_module).eval(), setup.face, path)
    return path


def trained_pairs(shipped: Path) -> tuple[ModelPair, ModelPair, str] | None:
    """The torch checkpoints the shipped models were exported from (``<cache>/default-models/seed0``), if
    they are on this machine and match the shipped ONNX files (max |torch - onnxruntime| < 1e-3 mm)."""
    import onnxruntime as ort

    work = cache_root("default-models", "seed0")
    s2d_ckpt, gan_ckpt = work / "s2d" / "best.pt", work / "gan" / "final.pt"
    if not (s2d_ckpt.is_file() and gan_ckpt.is_file()):
        return None
    from training.gan.train import load_generator
    from training.s2d.checkpoint import load_decoder

    dec, gen = load_decoder(s2d_ckpt).eval(), load_generator(gan_ckpt).eval()
    x = torch.randn(4, 68, 3, generator=torch.Generator().manual_seed(0)) * 2.0
    z = torch.randn(4, 128, generator=torch.Generator().manual_seed(1))
    lab = torch.arange(4) % 2
    with torch.no_grad():
        d_t, (q_t, a_t) = dec(x).numpy(), gen(z, lab, 1 - lab)
    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    d_o = ort.InferenceSession(str(shipped / "decoder.onnx"), opts).run(None, {"landmark_displacement": x.numpy()})[0]
    q_o, a_o = ort.InferenceSession(str(shipped / "generator.onnx"), opts).run(
        None, {"z": z.numpy(), "start": lab.numpy(), "end": (1 - lab).numpy()})
    err = max(float(np.abs(d_t - d_o).max()), float(np.abs(q_t.numpy() - q_o).max()),
              float(np.abs(a_t.numpy() - a_o).max()))
    if err > 1e-3:
        return None
    return (ModelPair(gen, shipped / "generator.onnx"), ModelPair(dec, shipped / "decoder.onnx"),
            f"{s2d_ckpt.parent.parent}, max |torch - onnxruntime| = {err:.1e}")
