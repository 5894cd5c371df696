"""The model bundle: where the models live, their manifest, integrity and contracts.

A models folder holds ``generator.onnx``, ``decoder.onnx``, ``face.ply`` (the default neutral face, mm)
and ``manifest.json``::

    {"format_version": 1,
     "files": {"generator.onnx": {"kind": "generator", "sha256": "...", "bytes": 123, "metadata": {...}},
               "decoder.onnx": {...}, "face.ply": {"kind": "face", "sha256": "...", "bytes": 456}}}

``metadata`` mirrors each ONNX model's ``metadata_props`` (string -> string; values are JSON). A models
folder is user input: :mod:`~facemotion_runtime.manifest` checks the manifest's schema and file names
(plain names inside the folder only) and every file's size and sha256 on the bytes that are then
parsed; :mod:`~facemotion_runtime.contracts` type-checks the metadata; the sessions
(:mod:`~facemotion_runtime.session`, created lazily, or all at once by :meth:`ModelBundle.open`)
check the ONNX files against that metadata and the input/output contract. Each problem raises
:class:`~facemotion_runtime.errors.ModelError` naming the file and the fix.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from . import contracts
from .contracts import (
    DecoderContract,
    GeneratorContract,
    decoder_io,
    generator_io,
    parse_decoder,
    parse_generator,
)
from .errors import MeshError, ModelError
from .manifest import MANIFEST, file_status, read_manifest, read_verified, sha256_file
from .mesh_io import Mesh, mesh_from_bytes
from .session import OnnxModel, check_threads

GENERATOR_FILE = "generator.onnx"
DECODER_FILE = "decoder.onnx"
FACE_FILE = "face.ply"
REQUIRED = (GENERATOR_FILE, DECODER_FILE, FACE_FILE)
MODELS_ENV = "FACEMOTION_MODELS"
FORMAT_VERSION, NORMALISATION = contracts.FORMAT_VERSION, contracts.NORMALISATION
AMPLITUDE, DECODER_IO = contracts.AMPLITUDE, contracts.DECODER_IO


def candidate_dirs() -> list[Path]:
    """Where models are looked for: ``$FACEMOTION_MODELS``, the wheel's bundled folder, the repo's ``models/``."""
    here = Path(__file__).resolve().parent
    dirs = [Path(os.environ[MODELS_ENV])] if os.environ.get(MODELS_ENV) else []
    return dirs + [here / "default_models", here.parent.parent / "models"]


def find_models_dir(models_dir: str | os.PathLike | None = None) -> Path:
    """The models folder: ``models_dir`` if given, else the first candidate holding a manifest."""
    if models_dir is not None:
        path = Path(models_dir)
        if path.exists() and not path.is_dir():
            raise ModelError(f"{path} is not a folder; give the models folder (it holds {MANIFEST})")
        if not (path / MANIFEST).exists():
            raise ModelError(f"{path} holds no {MANIFEST}; give a folder built by export.build_default_models")
        return path
    for path in candidate_dirs():
        if (path / MANIFEST).is_file():
            return path
    raise ModelError("no facemotion models found (looked in " + ", ".join(map(str, candidate_dirs())) +
                     "); reinstall facemotion-runtime or give --models DIR")


def verify_file(directory: Path, name: str, entry: dict) -> None:
    """Raise :class:`ModelError` naming ``name`` unless it matches its (schema-checked) manifest entry."""
    read_verified(directory, name, entry)


class ModelBundle:
    """A verified models folder: contracts, the default face, and lazy ONNX sessions.

    Construction reads nothing outside ``directory``, checks every listed file's size and sha256, the
    contracts and the face; :meth:`open` also opens (and checks) both sessions, as the first run would.
    """

    def __init__(self, directory: str | os.PathLike, providers: list[str] | None = None,
                 threads: int | None = None):
        self.directory = Path(directory)
        self.manifest = read_manifest(self.directory, REQUIRED)
        files = self.manifest["files"]
        for name in sorted(set(files) - {FACE_FILE}):
            verify_file(self.directory, name, files[name])
        face_bytes = read_verified(self.directory, FACE_FILE, files[FACE_FILE])
        gen_meta = files[GENERATOR_FILE].get("metadata", {})
        dec_meta = files[DECODER_FILE].get("metadata", {})
        self.generator_contract = parse_generator(gen_meta, GENERATOR_FILE)
        self.decoder_contract = parse_decoder(dec_meta, DECODER_FILE)
        try:
            self.face: Mesh = mesh_from_bytes(face_bytes, FACE_FILE)
        except MeshError as exc:
            raise ModelError(f"the models' {exc}; rebuild the models") from None
        dc = self.decoder_contract
        if len(self.face.vertices) != dc.num_vertices or self.face.topology_hash != dc.topology_hash:
            raise ModelError(f"{FACE_FILE} is not in the decoder's topology ({len(self.face.vertices)} vertices, "
                             f"hash {self.face.topology_hash}; decoder: {dc.num_vertices}, {dc.topology_hash})")
        if len(dc.landmarks) != self.generator_contract.num_landmarks:
            raise ModelError(f"the decoder has {len(dc.landmarks)} landmarks, the generator "
                             f"{self.generator_contract.num_landmarks}; rebuild the models together")
        # ``threads`` = concurrent single-threaded decoder runs over frame chunks; the generator's one short run
        # per call gets the caller's thread (an intra-op pool would only spin through the decode, see session.py)
        self.threads = check_threads(threads or None)
        self.generator = OnnxModel(self.directory / GENERATOR_FILE, providers, 1, gen_meta,
                                   entry=files[GENERATOR_FILE], io=generator_io(self.generator_contract))
        self.decoder = OnnxModel(self.directory / DECODER_FILE, providers, 1, dec_meta,
                                 entry=files[DECODER_FILE], io=decoder_io(dc), workers=self.threads)

    @classmethod
    def load(cls, models_dir: str | os.PathLike | None = None, providers: list[str] | None = None,
             threads: int | None = None) -> ModelBundle:
        """Find (see :func:`find_models_dir`) and verify a models folder; sessions open on first use."""
        return cls(find_models_dir(models_dir), providers, threads)

    def open(self) -> ModelBundle:
        """Open both sessions and run each once on a minimal input, checking what every run checks.

        ``facemotion info`` and ``generate``/``transfer`` call this before any work, so a model that
        fails its contract only when run is refused up front.
        """
        gc = self.generator_contract
        self.generator.run(None, {"z": np.zeros((1, gc.latent_dim), np.float32),
                                  "start": np.zeros(1, np.int64), "end": np.zeros(1, np.int64)})
        self.decoder.run(None, {"landmark_displacement": np.zeros((1, gc.num_landmarks, 3), np.float32)})
        return self

    @property
    def labels(self) -> list[str]:
        return list(self.generator_contract.labels)


__all__ = ["AMPLITUDE", "DECODER_FILE", "DECODER_IO", "FACE_FILE", "FORMAT_VERSION", "GENERATOR_FILE",
           "MANIFEST", "NORMALISATION", "REQUIRED", "DecoderContract", "GeneratorContract", "ModelBundle",
           "candidate_dirs", "file_status", "find_models_dir", "parse_decoder", "parse_generator",
           "read_manifest", "sha256_file", "verify_file"]
