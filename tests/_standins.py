"""Tiny stand-in generator and decoder with the real ONNX contracts, and a models folder built from them.

* :class:`StandInDecoder`: ``landmark_displacement`` (B, 68, 3) mm -> ``displacement`` (B, N, 3) mm, with
  an up-sampling gather (<= 3 coarse vertices times fixed weights) and a spiral-style gather + linear.
* :class:`StandInGenerator`: ``z`` (B, 128), ``start``/``end`` (B,) int64 -> unit SRVF (B, 29, 68, 3)
  (exp at a fixed point ``p`` of the sphere, inside the graph) and ``amplitude`` (B,).
The face is an icosphere of radius 80 mm (162 vertices) with 68 fixed landmark vertices.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import trimesh
from facemotion_runtime.mesh_io import faces_hash

LABELS = ["neutral", "bareteeth", "cheeks_in", "eyebrow", "high_smile", "lips_back", "lips_up",
          "mouth_down", "mouth_extreme", "mouth_middle", "mouth_open", "mouth_side", "mouth_up"]
N_SAMPLES, K = 29, 68


def face_mesh() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices (162, 3) mm, faces (320, 3), landmarks (68,)) of the stand-in face."""
    ico = trimesh.creation.icosphere(subdivisions=2, radius=80.0)
    v = np.asarray(ico.vertices, dtype=np.float64)
    v[:, 2] *= 0.6  # not a perfect sphere: a flattened face-like blob
    landmarks = np.sort(np.random.default_rng(7).choice(len(v), K, replace=False))
    return v, np.asarray(ico.faces, dtype=np.int64), landmarks


class StandInDecoder(torch.nn.Module):
    """A small spiral-gather decoder with the S2D-Dec ONNX contract."""

    def __init__(self, vertices: np.ndarray, channels: int = 8, spiral: int = 7, seed: int = 0):
        super().__init__()
        torch.manual_seed(seed)
        n = len(vertices)
        coarse = 42  # the first 42 vertices of an icosphere(2) are those of icosphere(1)
        d = np.linalg.norm(vertices[:, None] - vertices[None, :coarse], axis=-1)
        up_idx = np.argsort(d, axis=1)[:, :3]
        w = 1.0 / (np.take_along_axis(d, up_idx, axis=1) + 1.0)
        dn = np.linalg.norm(vertices[:, None] - vertices[None], axis=-1)
        self.register_buffer("up_idx", torch.as_tensor(up_idx, dtype=torch.int64))
        self.register_buffer("up_w", torch.as_tensor(w / w.sum(1, keepdims=True), dtype=torch.float32))
        self.register_buffer("spiral", torch.as_tensor(np.argsort(dn, axis=1)[:, :spiral], dtype=torch.int64))
        self.coarse, self.channels, self.n = coarse, channels, n
        self.fc = torch.nn.Linear(K * 3, coarse * channels)
        self.conv = torch.nn.Linear(spiral * channels, 3)

    def forward(self, landmark_displacement: torch.Tensor) -> torch.Tensor:
        b = landmark_displacement.shape[0]
        x = self.fc(landmark_displacement.reshape(b, K * 3)).reshape(b, self.coarse, self.channels)
        x = (x[:, self.up_idx] * self.up_w[None, :, :, None]).sum(dim=2)  # (B, N, C)
        x = torch.tanh(x)[:, self.spiral].reshape(b, self.n, -1)  # (B, N, S*C)
        return self.conv(x) * 5.0


def _inner(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a * b).sum(dim=(-3, -2, -1)) / a.shape[-3]


class StandInGenerator(torch.nn.Module):
    """A small conditional generator with the Motion3DGAN ONNX contract."""

    def __init__(self, num_labels: int = len(LABELS), latent_dim: int = 128, seed: int = 0):
        super().__init__()
        torch.manual_seed(seed)
        p = torch.randn(N_SAMPLES, K, 3)
        self.register_buffer("p", p / _inner(p, p).sqrt())
        self.embed = torch.nn.Embedding(num_labels, 8)
        self.net = torch.nn.Sequential(torch.nn.Linear(latent_dim + 16, 32), torch.nn.Tanh(),
                                       torch.nn.Linear(32, N_SAMPLES * K * 3))
        self.amp = torch.nn.Linear(latent_dim + 16, 1)

    def forward(self, z: torch.Tensor, start: torch.Tensor, end: torch.Tensor):
        h = torch.cat([z, self.embed(start), self.embed(end)], dim=1)
        v = self.net(h).reshape(-1, N_SAMPLES, K, 3) * 0.3
        v = v - _inner(self.p, v)[:, None, None, None] * self.p  # tangent at p
        t = _inner(v, v).clamp_min(0).sqrt()[:, None, None, None]
        sinc = torch.where(t > 1e-6, torch.sin(t) / t.clamp_min(1e-6), torch.ones_like(t))
        q = torch.cos(t) * self.p + sinc * v
        return q, torch.nn.functional.softplus(self.amp(h)[:, 0]) * 0.1 + 0.05


def prototypes(seed: int = 3) -> np.ndarray:
    """Normalised apex displacements (13, 68, 3); neutral's is zero."""
    protos = np.random.default_rng(seed).normal(0, 0.004, (len(LABELS), K, 3))
    protos[0] = 0.0
    return protos


def build_models(directory: Path, seed: int = 0) -> Path:
    """Export the stand-ins into ``directory`` (generator.onnx, decoder.onnx, face.ply, manifest.json)."""
    from export.export_decoder import export_decoder, write_face
    from export.export_generator import export_generator
    from export.manifest import write_manifest

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    v, f, lm = face_mesh()
    export_decoder(StandInDecoder(v, seed=seed), directory / "decoder.onnx", num_vertices=len(v),
                   topology_hash=faces_hash(f, len(v)), landmarks=lm, training_data="stand-in",
                   training_command="tests/_standins.py")
    export_generator(StandInGenerator(seed=seed), directory / "generator.onnx", labels=LABELS,
                     prototypes=prototypes(), training_data="stand-in", training_command="tests/_standins.py")
    write_face(directory / "face.ply", v, f)
    write_manifest(directory)
    return directory


_BUILT: dict[str, Path] = {}


def cached_models(tmp_path_factory) -> Path:
    """One stand-in models folder per test session (treat it as read-only; copy it to modify)."""
    if "dir" not in _BUILT:
        _BUILT["dir"] = build_models(tmp_path_factory.mktemp("standin-models"))
    return _BUILT["dir"]


def standin_arkit_rig(seed: int = 5):
    """A stand-in :class:`~facemotion_runtime.arkit_rig.ArkitRig` on the stand-in face: 51 smooth local
    shapes (Gaussian bumps around random centres, up to ~6 mm), ``tongueOut`` absent (zero), as ICT-FaceKit."""
    from facemotion_runtime.arkit_names import ARKIT_INDEX, ARKIT_NAMES
    from facemotion_runtime.arkit_rig import ArkitRig

    v, _, lm = face_mesh()
    rng = np.random.default_rng(seed)
    centres = v[rng.choice(len(v), len(ARKIT_NAMES), replace=False)]
    dist = np.linalg.norm(v[None] - centres[:, None], axis=-1)  # (52, N)
    bump = np.exp(-((dist / 30.0) ** 2))
    deltas = bump[..., None] * rng.normal(0, 3.0, (len(ARKIT_NAMES), 1, 3))
    present = np.ones(len(ARKIT_NAMES), bool)
    present[ARKIT_INDEX["tongueOut"]] = False
    deltas[~present] = 0.0
    return ArkitRig(deltas, present, lm, "stand-in")


def add_arkit_kinds(directory: Path, default: str = "rig") -> Path:
    """Add ``rig.npz`` and ``linear.npz`` (the landmark pseudo-inverse of the stand-in rig) and a
    ``decoders`` manifest section with ``default`` to a stand-in models folder."""
    import json

    from export.decoder_kinds import write_kinds
    from export.manifest import write_manifest

    directory = Path(directory)
    rig = standin_arkit_rig()
    design = rig.landmark_design()
    linear_map = np.zeros((design.shape[0], design.shape[1]), np.float32)
    linear_map[:, rig.present] = np.linalg.pinv(design[:, rig.present]).T
    write_kinds(directory, rig, linear_map, "stand-in")
    solver = {"ridge": 0.0, "unseen": ["tongueOut"]}
    decoders = {"default": default, "kinds": {
        "s2d": {"file": "decoder.onnx", "blendshapes": "dense", **solver},
        "linear": {"file": "linear.npz", "blendshapes": "dense", **solver},
        "rig": {"file": "rig.npz", "blendshapes": "landmarks", **solver}}, "scores": {}}
    write_manifest(directory, extra={"decoders": decoders, "source": {"face": "stand-in"}})
    json.loads((directory / "manifest.json").read_text())
    return directory
