"""The public API: :class:`FaceMotion` turns label sequences (or landmark tracks) into 4D face sequences.

Pipeline of :meth:`FaceMotion.generate`, for labels ``[l0, l1, ..., lk]`` (k transitions):

1. the generator gives each pair ``(l_i, l_i+1)`` a unit SRVF (29, 68, 3) and an amplitude (curve length
   of the track normalised by the face's neutral landmarks), ``z`` from ``np.random.default_rng(seed)``;
2. each motion is re-sampled in SRVF time to ``frames`` frames and played from the previous transition's
   last frame (the first starts at the neutral landmarks, or for a non-neutral first label the neutral
   plus its prototype apex displacement (generator metadata ``prototypes``)), reference = the neutral
   landmarks; a transition into "neutral" ends on the neutral; consecutive transitions share their
   boundary frame, so there are ``k*(frames-1)+1`` frames. Steps 1-2 are :func:`~.compose.compose`,
   the one composition (the GAN evaluation and the benchmark run it too);
3. the decoder maps landmark displacements (track - neutral landmarks, mm) to vertex displacements in
   runs of at most :func:`decode_chunk_of` frames, as few as ``threads`` allow, at most ``threads`` at once
   (:func:`~.session.balanced_runs`), added to the neutral mesh (:func:`~.motion.displace`).

Everything is in millimetres; a mesh given in other ``units`` is converted on read and the sequence is
in mm. Sessions are shared and thread-safe, so one :class:`FaceMotion` may serve several threads.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from collections.abc import Sequence as Seq
from pathlib import Path

import numpy as np

from . import compose
from .decoder_open import open_decoder
from .errors import InputError, ModelError
from .fitted import FittedFace, FittedTemplate, fitted_neutral, is_fitted_path, output_topology
from .label_names import resolve_label
from .limits import check_fps, check_frames, check_memory, check_total
from .mesh_io import MAX_COORDINATE, Mesh, check_topology, check_vertices, read_mesh
from .models import DECODER_FILE, ModelBundle
from .motion import Motion, encode_motion, landmark_track
from .normalise import normalise
from .sequence import Sequence, collect, concat
from .units import unit_scale
from .writers import SequenceInfo, check_target, write_chunks

DEFAULT_CHUNK = 64  # frames per yielded/written chunk
DECODE_CHUNK = 4  # frames per decoder run where the decoder's metadata names none (docs/performance.md)


def decode_chunk_of(bundle: ModelBundle) -> int:
    """Frames per decoder run: the decoder's own ``decode_chunk`` metadata (the run size its export measured
    fastest; the fused graph's is 16), else :data:`DECODE_CHUNK`."""
    meta = bundle.manifest["files"][DECODER_FILE].get("metadata", {})
    try:
        return max(1, int(json.loads(meta["decode_chunk"])))
    except (KeyError, TypeError, ValueError):
        return DECODE_CHUNK


def finite(array, name: str, shape_tail: tuple[int, ...] | None = None, bound: float | None = None) -> np.ndarray:
    """``array`` as float64, rejecting non-numbers, NaN/inf, values beyond ``bound`` and a wrong trailing shape."""
    try:
        a = np.asarray(array)
    except (ValueError, TypeError):  # ragged nested lists
        raise InputError(f"{name} must be a regular array of numbers") from None
    if a.dtype.kind not in "biuf":
        raise InputError(f"{name} must hold numbers, got {a.dtype}")
    a = a.astype(np.float64)
    if shape_tail is not None and a.shape[a.ndim - len(shape_tail):] != shape_tail:
        raise InputError(f"{name} must have shape (..., {', '.join(map(str, shape_tail))}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} holds NaN or inf values; clean the input")
    if bound is not None and a.size and np.abs(a).max() > bound:
        raise InputError(f"{name} reaches {np.abs(a).max():.3g}, beyond {bound:.0e}; a face is about 200 mm "
                         "across: check the units")
    return a


def _kabsch(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The rotation R (3, 3) minimising ||(source - mean) R^T - (target - mean)||."""
    a, b = source - source.mean(0), target - target.mean(0)
    u, _, vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(u @ vt))
    return (u @ np.diag([1.0, 1.0, d]) @ vt).T


class FaceMotion:
    """Generate expression animations and transfer landmark tracks, with ONNX models."""

    def __init__(self, bundle: ModelBundle, decode_chunk: int | None = None, anchor_neutral: bool = True,
                 decoder: str | None = None, anchor_apex: bool = True, variety: float = 1.0):
        self.bundle = bundle
        self.variety = variety
        #: frames per decoder run (default: :func:`decode_chunk_of` the bundle); up to ``threads`` run at once
        self.decode_chunk = max(1, int(decode_chunk or decode_chunk_of(bundle)))
        #: the decoder kind in use (``s2d``, ``linear`` or ``rig``; default: the bundle's, see :mod:`.decoders`)
        self.decoder = open_decoder(bundle, decoder, self.decode_chunk)
        #: a transition that ends in "neutral" ends exactly on the face's neutral landmarks: the generated
        #: end's offset is spread linearly over that transition, so drift cannot build up across a sequence
        self.anchor_neutral = bool(anchor_neutral)
        #: each transition's end lands where its motion lands from the start label's apex: the offset of a
        #: start that is not that apex (the previous generated end) is removed linearly along the transition,
        #: so ends that miss their apex do not carry into the next transition (:func:`~.compose.apex_correction`)
        self.anchor_apex = bool(anchor_apex)

    @property
    def variety(self) -> float:
        """How far generated motions range around their label pair's typical motion: the seed's noise is
        scaled by it (1, the default: the generator's full range, the draws it was trained on; 0: one typical
        motion per label pair whatever the seed). Lower it for motions that read more surely as their labels
        (``docs/gan.md``: the trade-off, measured)."""
        return self._variety

    @variety.setter
    def variety(self, value: float) -> None:
        self._variety = compose.check_variety(value)

    @classmethod
    def load(cls, models_dir: str | os.PathLike | None = None, *, threads: int | None = None,
             providers: list[str] | None = None, decoder: str | None = None) -> FaceMotion:
        """Open the bundled models (or ``models_dir``); sessions start on first use.

        ``decoder`` picks a decoder kind the bundle has (``"s2d"``, ``"linear"``, ``"rig"``; default: the
        one its build measured as the most accurate, :attr:`ModelBundle.default_decoder`).
        """
        return cls(ModelBundle.load(models_dir, providers, threads), decoder=decoder)

    @property
    def labels(self) -> list[str]:
        """The expression labels the generator knows."""
        return self.bundle.labels

    @property
    def face(self) -> Mesh:
        """The default neutral face (mm)."""
        return self.bundle.face

    @property
    def landmark_indices(self) -> np.ndarray:
        return self.bundle.decoder_contract.landmarks

    # ----------------------------------------------------------------------------------------- inputs
    def neutral(self, mesh: str | os.PathLike | Mesh | None = None, units: str = "mm") -> Mesh:
        """The neutral face to animate, in mm, checked against the decoder's topology (a fitted face: its
        fitted template, whose frames :meth:`_frames` maps to the user's mesh)."""
        scale = unit_scale(units)
        if mesh is None or (mesh is self.face and scale == 1.0):  # the bundled face (checked when loaded)
            return self.face
        if isinstance(mesh, (FittedFace, FittedTemplate)) or is_fitted_path(mesh):  # animate its template
            return fitted_neutral(mesh, self.face.faces)
        m = mesh if isinstance(mesh, Mesh) else read_mesh(mesh)
        vertices = check_vertices(m.vertices, "mesh vertices").astype(np.float64)  # MeshError, as from a file
        dc = self.bundle.decoder_contract
        check_topology(m, dc.num_vertices, dc.topology_hash, what=f"mesh {mesh}" if not isinstance(mesh, Mesh)
                       else "the mesh")
        return Mesh(vertices * scale, np.asarray(m.faces))

    def fit(self, mesh: str | os.PathLike | Mesh, landmarks=None, *, units: str = "mm",
            progress: bool = False) -> FittedFace:
        """Fit the bundled face to ``mesh`` of any topology (``[fit]`` extra; see :mod:`~.fit`), for ``mesh=``."""
        from .fit import fit_face

        return fit_face(self.face, self.landmark_indices, mesh, landmarks, units_scale=unit_scale(units),
                        progress=progress)

    def _label_ids(self, labels: Seq[str]) -> np.ndarray:
        if isinstance(labels, str):
            labels = [s.strip() for s in labels.split(",") if s.strip()]
        if len(labels) < 2:
            raise InputError(f"give at least two labels (one transition), got {list(labels)}")
        return compose.label_ids([resolve_label(lab, self.labels) for lab in labels], self.labels)

    # ---------------------------------------------------------------------------------------- stages
    @property
    def generator(self) -> compose.GeneratorFn:
        """The generator callable ``(z, start, end) -> (unit srvf, amplitude)`` of :mod:`~.compose`."""
        return compose.onnx_callable(self.bundle.generator)

    def _compose_args(self) -> dict:
        gc = self.bundle.generator_contract
        return {"labels": gc.labels, "prototypes": gc.prototypes, "latent_dim": gc.latent_dim, "variety": self.variety}

    def motions(self, start: np.ndarray, end: np.ndarray, z: np.ndarray) -> Motion:
        """Generator outputs for label-id pairs: unit SRVFs (B, 29, 68, 3) float64 and amplitudes (B,)."""
        return compose.motions(self.generator, start, end, finite(z, "z"))

    def landmark_track(self, labels: Seq[str], *, seed: int | None = None, frames: int = 30,
                       neutral_landmarks: np.ndarray | None = None) -> tuple[np.ndarray, list[str]]:
        """The landmark track (k*(frames-1)+1, 68, 3) mm of a label sequence, and a label per frame.

        The composition is :func:`~.compose.compose` (shared with the GAN evaluation).
        """
        ids = self._label_ids(labels)
        lm = self.face.vertices[self.landmark_indices] if neutral_landmarks is None else neutral_landmarks
        track = compose.compose(self.generator, lm, ids, seed, frames=frames, anchor_neutral=self.anchor_neutral,
                                anchor_apex=self.anchor_apex, **self._compose_args())
        return track, compose.frame_labels([self.labels[i] for i in ids], frames)

    def decode(self, landmark_displacement: np.ndarray, chunk: int | None = None) -> np.ndarray:
        """Dense displacements (T, N, 3) mm from landmark displacements (T, 68, 3) mm with the decoder in
        use (:attr:`decoder`; an ``s2d`` decoder runs ``chunk`` frames at a time, default :attr:`decode_chunk`)."""
        d = finite(landmark_displacement, "landmark displacement", (len(self.landmark_indices), 3))
        d = d.reshape(-1, *d.shape[-2:]).astype(np.float32)
        if len(d) == 0:
            return np.zeros((0, self.bundle.decoder_contract.num_vertices, 3), np.float32)
        return self.decoder.decode(d, chunk or self.decode_chunk)

    def blendshapes(self, landmark_displacement: np.ndarray, dense: np.ndarray | None = None) -> np.ndarray | None:
        """ARKit weights (T, 52) float32 in [0, 1] of landmark displacements (T, 68, 3) mm (None: the
        bundle has no ARKit rig); ``dense``: their decoded displacements, if already at hand."""
        d = finite(landmark_displacement, "landmark displacement", (len(self.landmark_indices), 3))
        d = d.reshape(-1, *d.shape[-2:])
        return self.decoder.blendshapes(d, self.decode(d) if dense is None and self.decoder.kind != "rig" else dense)

    def _frames(self, track: np.ndarray, neutral: Mesh, labels: list[str], fps: float,
                chunk: int) -> Iterator[Sequence]:
        lm = neutral.vertices[self.landmark_indices]
        fitted = getattr(neutral, "fitted", None)  # a fitted face: each chunk mapped to the user's mesh, re-checked
        _, faces, out_lm = output_topology(neutral)
        for i in range(0, len(track), chunk):
            ld = (track[i:i + chunk] - lm).astype(np.float32)
            v, weights = self.decoder.decode_onto(neutral.vertices, ld, self.decode_chunk)
            yield Sequence(v if fitted is None else fitted.map(v), faces,
                           self.landmark_indices if out_lm is None else out_lm, labels[i:i + chunk], fps,
                           blendshapes=weights, uv=getattr(fitted, "uv", None), checked=fitted is None)
            del v, weights  # a chunk the consumer dropped is freed before the next is decoded

    def _total(self, labels: Seq[str], frames: int, num_vertices: int | None = None) -> int:
        """Frames of a label sequence, within the size bounds (:mod:`.limits`); with ``num_vertices``,
        also the memory of the whole result."""
        total = check_frames(len(self._label_ids(labels)) - 1, frames)
        track_bytes = total * len(self.landmark_indices) * 3 * 8 * 4  # the track and its intermediates
        if num_vertices is None:
            check_memory(track_bytes, f"a track of {total:,} frames", "use fewer frames or labels")
        else:
            check_memory(track_bytes + total * num_vertices * 3 * 5, f"a sequence of {total:,} frames held in "
                         "memory", "stream it with generate_to(path, ...) or generate_chunks(...)")
        return total

    def _info(self, neutral: Mesh, fps: float, total: int) -> SequenceInfo:
        """What the writers know before the first chunk (the face's ARKit shapes where the bundle has them)."""
        rig = self.bundle.arkit_rig()
        base, faces, out_lm = output_topology(neutral)  # the user's mesh, for a fitted face
        fitted = getattr(neutral, "fitted", None)  # a fitted face: its UVs, the shapes carried to its vertices
        shapes = None if rig is None else rig.deltas if fitted is None else fitted.map_shapes(rig.deltas)
        return SequenceInfo(faces, self.landmark_indices if out_lm is None else out_lm, len(base), fps, "mm",
                            total, base, shapes, getattr(fitted, "uv", None))

    def _outputs(self, path, format, also, overwrite) -> list[tuple]:
        """The output targets, each checked (:func:`.writers.check_target`) before any work."""
        targets = [(path, format)] + [(p, None) for p in also]
        for p, f in targets:
            check_target(p, f, overwrite=overwrite)
        return targets

    # ---------------------------------------------------------------------------------------- public
    def generate_chunks(self, labels: Seq[str], *, mesh: str | os.PathLike | Mesh | None = None,
                        units: str = "mm", seed: int | None = None, frames: int = 30, fps: float = 30.0,
                        chunk: int = DEFAULT_CHUNK) -> Iterator[Sequence]:
        """Like :meth:`generate`, yielding consecutive chunks of at most ``chunk`` frames (bounded memory)."""
        fps = check_fps(fps)
        neutral, track, frame_labels = self._plan(labels, mesh, units, seed, frames)
        yield from self._frames(track, neutral, frame_labels, fps, chunk)

    def _plan(self, labels, mesh, units, seed, frames) -> tuple[Mesh, np.ndarray, list[str]]:
        neutral = self.neutral(mesh, units)
        self._total(labels, frames)
        track, frame_labels = self.landmark_track(labels, seed=seed, frames=frames,
                                                  neutral_landmarks=neutral.vertices[self.landmark_indices])
        return neutral, track, frame_labels

    def generate(self, labels: Seq[str], *, mesh: str | os.PathLike | Mesh | None = None, units: str = "mm",
                 seed: int | None = None, frames: int = 30, fps: float = 30.0) -> Sequence:
        """Animate ``mesh`` (default: the bundled face) through ``labels``; ``frames`` per transition."""
        fps = check_fps(fps)
        neutral = self.neutral(mesh, units)
        total = self._total(labels, frames, len(output_topology(neutral)[0]))  # checked once (not in _plan)
        track, frame_labels = self.landmark_track(labels, seed=seed, frames=frames,
                                                  neutral_landmarks=neutral.vertices[self.landmark_indices])
        return collect(self._frames(track, neutral, frame_labels, fps, DEFAULT_CHUNK), total)

    def generate_to(self, path: str | os.PathLike, labels: Seq[str], *, format: str | None = None,
                    also: Seq[str | os.PathLike] = (), overwrite: bool = False,
                    mesh: str | os.PathLike | Mesh | None = None, units: str = "mm", seed: int | None = None,
                    frames: int = 30, fps: float = 30.0, chunk: int = DEFAULT_CHUNK,
                    progress: bool = False) -> Path:
        """Generate straight to ``path`` chunk by chunk (memory: one chunk): any format of
        :mod:`facemotion_runtime.writers` (.npz, .glb, a frame folder, .gif/.png), from ``format`` or
        the suffix (none: a folder of OBJ frames). ``also``: more outputs fed the same frames (format from
        each suffix), e.g. a ``.gif`` preview. Every target and size is checked before the work;
        ``overwrite`` allows replacing a non-empty folder that is not a previous frame output.
        """
        fps = check_fps(fps)
        targets = self._outputs(path, format, also, overwrite)
        neutral = self.neutral(mesh, units)
        total = self._total(labels, frames)
        info = self._info(neutral, fps, total)
        chunks = self.generate_chunks(labels, mesh=neutral, seed=seed, frames=frames, fps=fps, chunk=chunk)
        return write_chunks(chunks, targets, info=info, overwrite=overwrite, progress=progress)[0]

    def interpolate(self, a: tuple[str, str], b: tuple[str, str], *, steps: int = 5, seed: int | None = None,
                    mesh: str | os.PathLike | Mesh | None = None, units: str = "mm", frames: int = 30,
                    fps: float = 30.0) -> list[Sequence]:
        """``steps`` sequences along the sphere geodesic from transition ``a`` to transition ``b``.

        Both transitions use the same latent ``z``; unit SRVFs follow :func:`~.sphere.geodesic`, the
        amplitude and the start landmarks are interpolated linearly (:func:`~.compose.interpolate`).
        """
        neutral = self.neutral(mesh, units)
        tracks = compose.interpolate(self.generator, neutral.vertices[self.landmark_indices], a, b, seed,
                                     steps=steps, frames=frames, **self._compose_args())
        names = [f"{a[1]}:{1 - tau:.2f}+{b[1]}:{tau:.2f}" for tau in np.linspace(0.0, 1.0, steps)]
        return [self._sequence(t, neutral, name, fps) for t, name in zip(tracks, names)]

    def interpolate_seeds(self, pair: tuple[str, str], seed_a: int, seed_b: int, *, steps: int = 5,
                          mesh: str | os.PathLike | Mesh | None = None, units: str = "mm", frames: int = 30,
                          fps: float = 30.0) -> list[Sequence]:
        """``steps`` sequences of one transition ``pair``, along the geodesic from seed ``seed_a`` to ``seed_b``.

        See :func:`~.compose.interpolate_seeds`; the start landmarks are the pair's start.
        """
        neutral = self.neutral(mesh, units)
        tracks = compose.interpolate_seeds(self.generator, neutral.vertices[self.landmark_indices], pair[0], pair[1],
                                           seed_a, seed_b, steps=steps, frames=frames, **self._compose_args())
        names = [f"{pair[1]}:seed{seed_a}:{1 - tau:.2f}+seed{seed_b}:{tau:.2f}" for tau in np.linspace(0.0, 1.0, steps)]
        return [self._sequence(t, neutral, name, fps) for t, name in zip(tracks, names)]

    def _sequence(self, track: np.ndarray, neutral: Mesh, label: str, fps: float) -> Sequence:
        return concat(list(self._frames(track, neutral, [label] * len(track), fps, DEFAULT_CHUNK)))

    def transfer_track(self, source_track: np.ndarray, target_landmarks: np.ndarray, *,
                       source_neutral: np.ndarray | None = None, source_units: str = "mm",
                       align: bool = True) -> np.ndarray:
        """The target landmark track (T, 68, 3) mm of a source track (T, 68, 3) played from ``target_landmarks``.

        The source motion is encoded as a SRVF in the normalised frame of ``source_neutral`` (default:
        the track's first frame) and played on the target from its neutral landmarks plus the scaled
        offset of the first frame, after rotating the source onto the target (Kabsch) if ``align``:
        ``target = lm + R (track - neutral) * scale(lm) / scale(neutral)``.
        """
        k = len(self.landmark_indices)
        track = finite(source_track, "source track", (k, 3), bound=MAX_COORDINATE)
        if track.ndim != 3 or len(track) < 1:
            raise InputError(f"source track must have shape (T, {k}, 3), got {track.shape}")
        track = track * unit_scale(source_units)
        if source_neutral is not None:
            src0 = finite(source_neutral, "source neutral", (k, 3), bound=MAX_COORDINATE)
            if src0.shape != (k, 3):
                raise InputError(f"source neutral must have shape ({k}, 3), got {src0.shape}")
            src0 = src0 * unit_scale(source_units)
        else:
            src0 = track[0]
        if np.linalg.norm(src0 - src0.mean(0)) <= 1e-9 * max(1.0, float(np.abs(src0).max())):
            raise InputError("the source neutral landmarks all coincide, so the source motion has no scale; "
                             "give a track whose first frame (or 'neutral') is a face")
        lm = np.asarray(target_landmarks, dtype=np.float64)
        rot = _kabsch(src0, lm) if align else np.eye(3)
        track, src0 = track @ rot.T, src0 @ rot.T
        start = lm + (track[0] - src0) * (normalise(lm).scale / normalise(src0).scale)
        if len(track) == 1:
            return start[None]
        return landmark_track(encode_motion(track, reference=src0), start, reference=lm)

    def _transfer_plan(self, source_track, mesh, source_neutral, units, source_units, align, in_memory):
        neutral = self.neutral(mesh, units)
        n = len(output_topology(neutral)[0])  # the output's vertices (the user's, for a fitted face)
        total = check_total(int(np.shape(source_track)[0]) if np.ndim(source_track) else 0)
        check_memory(total * (len(self.landmark_indices) * 3 * 8 * 6 + (n * 3 * 5 if in_memory else 0)),
                     f"a transfer of {total:,} frames", "stream it with transfer_to(path, ...)" if in_memory
                     else "use a shorter source track")
        target = self.transfer_track(source_track, neutral.vertices[self.landmark_indices],
                                     source_neutral=source_neutral, source_units=source_units, align=align)
        return neutral, target

    def transfer(self, source_track: np.ndarray, *, mesh: str | os.PathLike | Mesh | None = None,
                 source_neutral: np.ndarray | None = None, units: str = "mm", source_units: str = "mm",
                 align: bool = True, fps: float = 30.0, label: str = "transfer") -> Sequence:
        """Carry a source landmark track (T, 68, 3) onto ``mesh`` (default: the bundled face).

        See :meth:`transfer_track`; the target track is decoded to dense frames on the target mesh.
        :meth:`transfer_to` streams the result to a file instead.
        """
        fps = check_fps(fps)
        neutral, target = self._transfer_plan(source_track, mesh, source_neutral, units, source_units, align, True)
        return collect(self._frames(target, neutral, [label] * len(target), fps, DEFAULT_CHUNK), len(target))

    def transfer_to(self, path: str | os.PathLike, source_track: np.ndarray, *, format: str | None = None,
                    also: Seq[str | os.PathLike] = (), overwrite: bool = False,
                    mesh: str | os.PathLike | Mesh | None = None, source_neutral: np.ndarray | None = None,
                    units: str = "mm", source_units: str = "mm", align: bool = True, fps: float = 30.0,
                    label: str = "transfer", chunk: int = DEFAULT_CHUNK, progress: bool = False) -> Path:
        """:meth:`transfer` straight to ``path``, chunk by chunk, as :meth:`generate_to` writes."""
        fps = check_fps(fps)
        targets = self._outputs(path, format, also, overwrite)
        neutral, target = self._transfer_plan(source_track, mesh, source_neutral, units, source_units, align, False)
        info = self._info(neutral, fps, len(target))
        chunks = self._frames(target, neutral, [label] * len(target), fps, chunk)
        return write_chunks(chunks, targets, info=info, overwrite=overwrite, progress=progress)[0]

    def retarget(self, character: str | os.PathLike, labels: Seq[str], out: str | os.PathLike, *,
                 seed: int | None = None, frames: int = 30, fps: float = 30.0, name: str = "facemotion"):
        """Animate a character's ARKit morph targets through ``labels``; write ``out`` (.glb).

        The ARKit weights are the generated sequence's ``blendshapes``; see
        :func:`facemotion_runtime.retarget.retarget_glb` (returns its report).
        """
        from .retarget import retarget_glb

        seq = self.generate(labels, seed=seed, frames=frames, fps=fps)
        weights = getattr(seq, "blendshapes", None)
        if weights is None:
            raise ModelError("these models do not solve ARKit weights; use models with ARKit shapes, or call "
                             "facemotion_runtime.retarget.retarget_glb with your own (T, 52) weights")
        return retarget_glb(character, weights, seq.fps, out, name=name)
