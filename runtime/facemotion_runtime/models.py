"""The model bundle: where the models live, their manifest, integrity and contracts.

A models folder holds ``generator.onnx``, ``decoder.onnx``, ``face.ply`` (the default neutral face, mm)
and ``manifest.json``::

    {"format_version": 1,
     "files": {"generator.onnx": {"kind": "generator", "sha256": "...", "bytes": 123, "metadata": {...}},
               "decoder.onnx": {...}, "face.ply": {"kind": "face", "sha256": "...", "bytes": 456}}}

``metadata`` mirrors each ONNX model's ``metadata_props`` (string -> string; values are JSON). Every file
is checked against its sha256 and size when the bundle loads, so a missing, truncated or tampered file
raises :class:`~facemotion_runtime.errors.ModelError` naming it. Sessions are created lazily.

Contract keys (``export.metadata`` writes them, this module reads them):

* all: ``format_version`` (int), ``kind`` ('generator' | 'decoder'), ``units`` ('mm'),
  ``training_data``, ``training_command`` (str).
* generator: ``labels`` (list[str], index = label id), ``frames`` (30; the SRVF has frames-1 samples),
  ``num_landmarks`` (68), ``latent_dim`` (128), ``normalisation`` (:data:`NORMALISATION`),
  ``amplitude`` (:data:`AMPLITUDE`), ``prototypes`` (labels x 68 x 3: each label's apex landmark
  displacement from neutral in the normalised frame of the neutral landmarks).
* decoder: ``num_vertices``, ``topology_hash`` (:func:`~facemotion_runtime.mesh_io.faces_hash`),
  ``landmarks`` (68 vertex indices), ``normalisation`` (:data:`DECODER_IO`).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .decoders import RIG_FILE, decoders_spec
from .errors import ModelError
from .mesh_io import Mesh, read_mesh
from .session import OnnxModel

FORMAT_VERSION = 1
MANIFEST = "manifest.json"
GENERATOR_FILE = "generator.onnx"
DECODER_FILE = "decoder.onnx"
FACE_FILE = "face.ply"
REQUIRED = (GENERATOR_FILE, DECODER_FILE, FACE_FILE)
NORMALISATION = "reference-landmarks-centred-unit-frobenius"
AMPLITUDE = "curve-length-of-normalised-track"
DECODER_IO = "landmark-displacement-mm-to-vertex-displacement-mm"
MODELS_ENV = "FACEMOTION_MODELS"


@dataclass(frozen=True)
class GeneratorContract:
    """What the generator expects and returns (from its metadata)."""

    labels: list[str]
    frames: int
    num_landmarks: int
    latent_dim: int
    prototypes: np.ndarray  # (L, 68, 3) normalised apex displacement per label
    training_data: str
    training_command: str

    def label_index(self, label: str) -> int:
        from .errors import LabelError

        try:
            return self.labels.index(label)
        except ValueError:
            raise LabelError(f"unknown label '{label}'; valid labels: {', '.join(self.labels)}") from None


@dataclass(frozen=True)
class DecoderContract:
    """What the decoder expects and returns (from its metadata)."""

    num_vertices: int
    topology_hash: str
    landmarks: np.ndarray  # (68,) int64 vertex indices
    training_data: str
    training_command: str


def _get(meta: dict[str, str], key: str, name: str):
    if key not in meta:
        raise ModelError(f"{name} has no '{key}' in its metadata; it was not exported by facemotion's export")
    try:
        return json.loads(meta[key])
    except json.JSONDecodeError:
        raise ModelError(f"{name}: metadata '{key}' is not valid JSON; re-export the model") from None


def _check_common(meta: dict[str, str], name: str, kind: str) -> None:
    version = _get(meta, "format_version", name)
    if version != FORMAT_VERSION:
        raise ModelError(f"{name} has model format version {version}, this facemotion-runtime reads "
                         f"version {FORMAT_VERSION}; upgrade facemotion-runtime or re-export the model")
    if _get(meta, "kind", name) != kind:
        raise ModelError(f"{name} is a '{_get(meta, 'kind', name)}' model, expected a '{kind}'")
    if _get(meta, "units", name) != "mm":
        raise ModelError(f"{name} works in '{_get(meta, 'units', name)}', facemotion needs 'mm'")


def parse_generator(meta: dict[str, str], name: str = GENERATOR_FILE) -> GeneratorContract:
    """Read and check a generator's metadata contract."""
    _check_common(meta, name, "generator")
    for key, want in (("normalisation", NORMALISATION), ("amplitude", AMPLITUDE)):
        if _get(meta, key, name) != want:
            raise ModelError(f"{name} uses {key} '{_get(meta, key, name)}', this runtime implements '{want}'")
    labels = [str(s) for s in _get(meta, "labels", name)]
    k = int(_get(meta, "num_landmarks", name))
    protos = np.asarray(_get(meta, "prototypes", name), dtype=np.float64)
    if protos.shape != (len(labels), k, 3):
        raise ModelError(f"{name}: prototypes have shape {protos.shape}, expected ({len(labels)}, {k}, 3)")
    return GeneratorContract(labels, int(_get(meta, "frames", name)), k, int(_get(meta, "latent_dim", name)),
                             protos, str(_get(meta, "training_data", name)),
                             str(_get(meta, "training_command", name)))


def parse_decoder(meta: dict[str, str], name: str = DECODER_FILE) -> DecoderContract:
    """Read and check a decoder's metadata contract."""
    _check_common(meta, name, "decoder")
    if _get(meta, "normalisation", name) != DECODER_IO:
        raise ModelError(f"{name} maps '{_get(meta, 'normalisation', name)}', this runtime expects '{DECODER_IO}'")
    landmarks = np.asarray(_get(meta, "landmarks", name), dtype=np.int64)
    n = int(_get(meta, "num_vertices", name))
    if landmarks.ndim != 1 or landmarks.min(initial=0) < 0 or landmarks.max(initial=0) >= n:
        raise ModelError(f"{name}: landmark indices do not fit its {n} vertices; re-export the model")
    return DecoderContract(n, str(_get(meta, "topology_hash", name)), landmarks,
                           str(_get(meta, "training_data", name)), str(_get(meta, "training_command", name)))


def sha256_file(path: str | os.PathLike) -> str:
    """Hex sha256 of a file, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def candidate_dirs() -> list[Path]:
    """Where models are looked for: ``$FACEMOTION_MODELS``, the wheel's bundled folder, the repo's ``models/``."""
    here = Path(__file__).resolve().parent
    dirs = [Path(os.environ[MODELS_ENV])] if os.environ.get(MODELS_ENV) else []
    return dirs + [here / "default_models", here.parent.parent / "models"]


def find_models_dir(models_dir: str | os.PathLike | None = None) -> Path:
    """The models folder: ``models_dir`` if given, else the first candidate holding a manifest."""
    if models_dir is not None:
        path = Path(models_dir)
        if not (path / MANIFEST).is_file():
            raise ModelError(f"{path} holds no {MANIFEST}; give a folder built by export.build_default_models")
        return path
    for path in candidate_dirs():
        if (path / MANIFEST).is_file():
            return path
    raise ModelError("no facemotion models found (looked in " + ", ".join(map(str, candidate_dirs())) +
                     "); reinstall facemotion-runtime or give --models DIR")


def read_manifest(directory: Path) -> dict:
    """Load and sanity-check ``manifest.json``."""
    try:
        manifest = json.loads((directory / MANIFEST).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ModelError(f"{directory / MANIFEST} is unreadable ({exc}); rebuild or reinstall the models") from None
    if not isinstance(manifest, dict) or manifest.get("format_version") != FORMAT_VERSION:
        raise ModelError(f"{directory / MANIFEST} has format version "
                         f"{manifest.get('format_version') if isinstance(manifest, dict) else '?'}, "
                         f"expected {FORMAT_VERSION}; upgrade facemotion-runtime or rebuild the models")
    files = manifest.get("files", {})
    for name in REQUIRED:
        if name not in files:
            raise ModelError(f"{directory / MANIFEST} does not list {name}; rebuild the models")
    return manifest


def file_status(directory: Path, name: str, entry: dict) -> str:
    """'ok', 'missing', 'truncated' (size differs) or 'modified' (sha256 differs)."""
    path = directory / name
    if not path.is_file():
        return "missing"
    if path.stat().st_size != int(entry.get("bytes", -1)):
        return "truncated"
    return "ok" if sha256_file(path) == entry.get("sha256") else "modified"


def verify_file(directory: Path, name: str, entry: dict) -> None:
    """Raise :class:`ModelError` naming ``name`` unless it matches its manifest entry."""
    status = file_status(directory, name, entry)
    fix = "reinstall facemotion-runtime or rebuild the models (python -m export.build_default_models)"
    if status == "missing":
        raise ModelError(f"model file {name} is missing from {directory}; {fix}")
    if status == "truncated":
        raise ModelError(f"model file {name} is truncated or resized ({(directory / name).stat().st_size} "
                         f"bytes, manifest says {entry.get('bytes')}); {fix}")
    if status == "modified":
        raise ModelError(f"model file {name} does not match its sha256 in {MANIFEST} (tampered or "
                         f"corrupt); {fix}")


class ModelBundle:
    """A verified models folder: contracts, the default face, and lazy ONNX sessions."""

    def __init__(self, directory: str | os.PathLike, providers: list[str] | None = None,
                 threads: int | None = None):
        self.directory = Path(directory)
        self.manifest = read_manifest(self.directory)
        files = self.manifest["files"]
        for name, entry in files.items():
            verify_file(self.directory, name, entry)
        gen_meta = files[GENERATOR_FILE].get("metadata", {})
        dec_meta = files[DECODER_FILE].get("metadata", {})
        self.generator_contract = parse_generator(gen_meta)
        self.decoder_contract = parse_decoder(dec_meta)
        self.face: Mesh = read_mesh(self.directory / FACE_FILE)
        dc = self.decoder_contract
        if len(self.face.vertices) != dc.num_vertices or self.face.topology_hash != dc.topology_hash:
            raise ModelError(f"{FACE_FILE} is not in the decoder's topology ({len(self.face.vertices)} vertices, "
                             f"hash {self.face.topology_hash}; decoder: {dc.num_vertices}, {dc.topology_hash})")
        if len(dc.landmarks) != self.generator_contract.num_landmarks:
            raise ModelError(f"the decoder has {len(dc.landmarks)} landmarks, the generator "
                             f"{self.generator_contract.num_landmarks}; rebuild the models together")
        self.generator = OnnxModel(self.directory / GENERATOR_FILE, providers, threads, gen_meta)
        self.decoder = OnnxModel(self.directory / DECODER_FILE, providers, threads, dec_meta)
        #: the manifest's ``decoders`` section (kinds, default, build scores; see :mod:`.decoders`)
        self.decoders = decoders_spec(self.manifest)
        self._arkit_rig = None

    @property
    def decoder_kinds(self) -> list[str]:
        """The decoder kinds this bundle has (``s2d``, ``linear``, ``rig``)."""
        return sorted(self.decoders["kinds"])

    @property
    def default_decoder(self) -> str:
        """The kind the bundle's build measured as the most accurate (``s2d`` for bundles without a rig)."""
        return str(self.decoders["default"])

    def arkit_rig(self):
        """The face's 52 ARKit shapes (:class:`~.arkit_rig.ArkitRig`, loaded once), or None without ``rig.npz``."""
        if self._arkit_rig is None and RIG_FILE in self.manifest["files"]:
            from .arkit_rig import ArkitRig

            rig = ArkitRig.load(self.directory / RIG_FILE)
            dc = self.decoder_contract
            if rig.num_vertices != dc.num_vertices or not np.array_equal(rig.landmarks, dc.landmarks):
                raise ModelError(f"{RIG_FILE} does not fit the decoder's face ({rig.num_vertices} vertices; "
                                 f"decoder: {dc.num_vertices}) or landmarks; rebuild the models together")
            self._arkit_rig = rig
        return self._arkit_rig

    @classmethod
    def load(cls, models_dir: str | os.PathLike | None = None, providers: list[str] | None = None,
             threads: int | None = None) -> ModelBundle:
        """Find (see :func:`find_models_dir`), verify and open a models folder."""
        return cls(find_models_dir(models_dir), providers, threads)

    @property
    def labels(self) -> list[str]:
        return list(self.generator_contract.labels)
