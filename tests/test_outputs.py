"""The output layer (facemotion_runtime.writers): one registry of chunk writers behind every output, and
output targets that never lose user data (issue 11: D10, D11, D12, D18, D19a, D1, D17)."""

from __future__ import annotations

import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from facemotion_runtime import Sequence, _atomic, writers
from facemotion_runtime.errors import InputError, OutputError
from facemotion_runtime.writers.base import ChunkWriter
from facemotion_runtime.writers.frames import MARKER


def _seq(frames: int = 5, shift: float = 0.0) -> Sequence:
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float32) * 10
    vertices = v[None] + (np.arange(frames)[:, None, None] + shift).astype(np.float32)
    return Sequence(vertices, np.array([[0, 1, 2], [0, 2, 3]]), np.array([0, 3]), [f"l{t}" for t in range(frames)])


# ------------------------------------------------------------------------------------- the registry
def test_one_error_for_unknown_formats(fm, tmp_path):
    expected = str(writers.unknown_format("mp4"))
    assert expected.startswith("unknown output format 'mp4'; use .npz, .glb, .json, .csv, .gif, .png, or a folder with format obj/ply")
    calls = [lambda: _seq().save(tmp_path / "x.mp4"), lambda: fm.generate_to(tmp_path / "x.mp4", ["neutral", "eyebrow"]),
             lambda: fm.transfer_to(tmp_path / "x.mp4", np.zeros((3, 68, 3))),
             lambda: writers.open_writer(tmp_path / "x.mp4", info=writers.SequenceInfo.of(_seq()))]
    for call in calls:
        with pytest.raises(OutputError) as err:
            call()
        assert str(err.value) == expected
    assert list(tmp_path.iterdir()) == []


def test_a_registered_format_serves_every_caller(fm, tmp_path):
    """A new writer registers once and Sequence.save / generate_to / transfer_to use it unchanged."""

    class LabelsWriter(ChunkWriter):  # one label per line, committed atomically
        def __init__(self, path, info, *, overwrite=False):
            super().__init__(path, info, overwrite=overwrite)
            self.lines = []

        def _add(self, chunk):
            self.lines += chunk.labels

        def _commit(self):
            from facemotion_runtime._atomic import atomic_path

            with atomic_path(self.path) as tmp:
                tmp.write_text("\n".join(self.lines) + "\n")

        def _abort(self):
            self.lines = []

    writers.register_format("labels", LabelsWriter, suffixes=[".labels"], summary="test")
    try:
        assert _seq(3).save(tmp_path / "a.labels").read_text() == "l0\nl1\nl2\n"
        out = fm.generate_to(tmp_path / "b.labels", ["neutral", "eyebrow"], frames=4, chunk=2)
        assert out.read_text().split() == fm.generate(["neutral", "eyebrow"], frames=4).labels
        track = fm.generate(["neutral", "eyebrow"], frames=4).landmarks
        assert fm.transfer_to(tmp_path / "c.labels", track).read_text().split() == ["transfer"] * 4
    finally:
        del writers.FORMATS["labels"]


def test_a_second_format_for_one_suffix_is_asked_for_by_name(tmp_path):
    """E.g. an ARKit-layout .glb beside ours: `format=` selects it, the suffix alone still selects glb."""

    class Other(ChunkWriter):
        def _add(self, chunk):
            pass

        def _commit(self):
            self.path.write_text("other")

        def _abort(self):
            pass

    writers.register_format("other_glb", Other, suffixes=[".glb"], infer=False)
    try:
        assert _seq().save(tmp_path / "a.glb", format="other_glb").read_text() == "other"
        assert _seq().save(tmp_path / "b.glb").read_bytes()[:4] == b"glTF"
        with pytest.raises(OutputError, match="has the suffix of format glb but format npz was asked"):
            _seq().save(tmp_path / "c.glb", format="npz")
        assert str(writers.unknown_format("x")).count(".glb") == 1
    finally:
        del writers.FORMATS["other_glb"]


def test_npz_layout_is_that_of_savez(tmp_path):
    seq = _seq(7)
    seq.save(tmp_path / "a.npz")
    np.savez_compressed(tmp_path / "ref.npz", vertices=seq.vertices, faces=seq.faces,
                        landmark_indices=seq.landmark_indices, labels=np.asarray(seq.labels, dtype=str),
                        fps=np.float64(seq.fps), units=np.asarray(seq.units), format_version=np.int64(1))
    with np.load(tmp_path / "a.npz") as a, np.load(tmp_path / "ref.npz") as r:
        assert sorted(a.files) == sorted(r.files)
        for k in r.files:
            assert a[k].dtype == r[k].dtype and a[k].shape == r[k].shape, k
            np.testing.assert_array_equal(a[k], r[k])


def test_generate_to_feeds_several_outputs_at_once(fm, tmp_path):
    pytest.importorskip("PIL")
    seq = fm.generate(["neutral", "high_smile"], seed=2, frames=8)
    out = fm.generate_to(tmp_path / "a.npz", ["neutral", "high_smile"], seed=2, frames=8, chunk=3,
                         also=[tmp_path / "p.gif", tmp_path / "b.glb"])
    np.testing.assert_array_equal(Sequence.load(out).vertices, seq.vertices)
    from facemotion_runtime.gltf_read import read_glb
    from PIL import Image

    np.testing.assert_allclose(read_glb(tmp_path / "b.glb").frames() * 1e3, seq.vertices, atol=0.05)
    assert Image.open(tmp_path / "p.gif").n_frames == 4  # 8 frames at 30 fps: every 2nd, at 15 fps


# ------------------------------------------------------------------------------------ transfer_to
def test_transfer_to_streams_what_transfer_returns(fm, tmp_path, monkeypatch):
    track, _ = fm.landmark_track(["neutral", "bareteeth", "eyebrow", "neutral"], seed=1, frames=200)
    whole = fm.transfer(track)
    path = fm.transfer_to(tmp_path / "t.npz", track, chunk=32)
    np.testing.assert_array_equal(Sequence.load(path).vertices, whole.vertices)
    # frames reach the writer chunk by chunk while the rest is still to be decoded (never all at once)
    decoded, seen = [], []
    real_decode = fm.decoder.decode
    monkeypatch.setattr(fm.decoder, "decode", lambda d, chunk=None: decoded.append(len(d)) or real_decode(d, chunk))

    class Spy(ChunkWriter):
        def _add(self, chunk):
            seen.append((chunk.num_frames, sum(decoded)))

        def _commit(self):
            pass

        def _abort(self):
            pass

    writers.register_format("spy", Spy, suffixes=[".spy"])
    try:
        fm.transfer_to(tmp_path / "t.spy", track, chunk=32)
    finally:
        del writers.FORMATS["spy"]
    assert sum(n for n, _ in seen) == len(track) == 598
    assert max(n for n, _ in seen) == 32 and seen[0] == (32, 32)  # the first chunk: 32 frames decoded


# ---------------------------------------------------------------------------------- output targets
def test_folder_output_never_deletes_what_it_did_not_write(tmp_path):
    """D10: a folder output used to delete the user's files (and a sibling .d.old)."""
    d = tmp_path / "d"
    (d / "sub").mkdir(parents=True)
    (d / "keep.txt").write_text("x")
    (tmp_path / ".d.old").mkdir()
    with pytest.raises(OutputError, match=r"not a facemotion frame folder \(it holds keep.txt, sub\).*--overwrite"):
        _seq().save(d, format="obj")
    assert (d / "keep.txt").read_text() == "x" and (d / "sub").is_dir()
    assert sorted(p.name for p in tmp_path.iterdir()) == [".d.old", "d"]
    # a previous output of ours is replaced without asking; one the user added a file to is not
    out = tmp_path / "frames"
    _seq(4).save(out, format="ply")
    _seq(3).save(out, format="obj")
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "frame_00000.obj", "frame_00001.obj", "frame_00002.obj"]
    (out / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match="notes.txt"):
        _seq(3).save(out, format="obj")
    # asked for explicitly, overwrite replaces the folder
    _seq(2).save(d, format="obj", overwrite=True)
    assert sorted(p.name for p in d.iterdir()) == [MARKER, "frame_00000.obj", "frame_00001.obj"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".d.old", "d", "frames"]


def test_a_file_is_never_replaced_by_a_folder(tmp_path):
    """D11: a folder output onto a file used to move the file to .notes.old and leave notes/ behind."""
    notes = tmp_path / "notes"
    notes.write_text("important")
    for kwargs in ({"format": "ply"}, {"format": "ply", "overwrite": True}):
        with pytest.raises(OutputError, match="is a file, not a folder"):
            _seq().save(notes, **kwargs)
    assert notes.read_text() == "important"
    assert [p.name for p in tmp_path.iterdir()] == ["notes"]
    with pytest.raises(OutputError, match="is a folder, and this output is one file"):
        _seq().save(tmp_path, format="npz")


def test_current_folder_and_above_are_refused(tmp_path, monkeypatch):
    """D12: `--out .` crashed (PosixPath('.') has an empty name)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine.txt").write_text("x")
    for target in (".", "..", "/", "sub/.."):
        with pytest.raises(OutputError, match="current folder"):
            _seq().save(target, overwrite=True)
    assert [p.name for p in tmp_path.iterdir()] == ["mine.txt"]


def test_concurrent_saves_of_one_folder(tmp_path):
    """D18: saves of one frame folder collided on a fixed `.frames.old` name and the folder went missing."""
    out = tmp_path / "frames"
    seqs = [_seq(3, shift=float(i)) for i in range(4)]
    stop = threading.Event()
    missing = []

    def watch():  # the folder, once there, is never absent
        while not stop.is_set():
            if not out.exists() and seen.is_set():
                missing.append(1)
            time.sleep(0.0002)

    seen = threading.Event()
    seqs[0].save(out)
    seen.set()
    watcher = threading.Thread(target=watch)
    watcher.start()
    try:
        with ThreadPoolExecutor(4) as pool:
            results = list(pool.map(lambda i: seqs[i % 4].save(out), range(60)))
    finally:
        stop.set()
        watcher.join()
    assert len(results) == 60
    names = sorted(p.name for p in out.iterdir())
    assert names == [MARKER, "frame_00000.obj", "frame_00001.obj", "frame_00002.obj"]
    assert [p.name for p in tmp_path.iterdir()] == ["frames"]  # no temporaries or old copies left
    if _atomic._RENAMEAT2 is not None:  # Linux: the old folder is swapped out in one step
        assert not missing


def test_a_failed_run_removes_the_folders_it_created(fm, tmp_path, monkeypatch):
    """D19a: `--out new/a/b/o.npz` failing half-way left new/a/b."""
    calls = []

    def failing_decode(d, chunk=None):
        calls.append(1)
        if len(calls) > 2:
            raise InputError("decoder failed half-way")
        return np.zeros((len(d), 162, 3), dtype=np.float32)

    monkeypatch.setattr(fm.decoder, "decode", failing_decode)
    for name in ("o.npz", "o.glb", "frames"):
        with pytest.raises(InputError, match="half-way"):
            fm.generate_to(tmp_path / "new" / "a" / "b" / name, ["neutral", "eyebrow", "neutral"], frames=40,
                           chunk=8)
        calls.clear()
        assert list(tmp_path.iterdir()) == [], name


# ------------------------------------------------------------------------------------------ sizes
def test_sizes_are_bounded_before_any_work(fm, tmp_path, monkeypatch):
    """D1: --frames 100000000 ended in a 152 GiB MemoryError; D17: a GLB past 4 GiB in struct.error."""
    runs = []
    real_motions = fm.motions
    monkeypatch.setattr(fm, "motions", lambda *a: runs.append(1) or real_motions(*a))
    with pytest.raises(InputError, match="at most 10,000"):
        fm.generate(["neutral", "eyebrow"], frames=100_000_000)
    with pytest.raises(InputError, match="at most 1,000,000 frames"):
        fm.generate_to(tmp_path / "a.npz", ["neutral", "eyebrow"] * 60, frames=10_000)
    monkeypatch.setattr("facemotion_runtime.limits.available_memory", lambda: 1 << 20)
    with pytest.raises(InputError, match=r"more than the 0.0 GiB available; stream it with generate_to"):
        fm.generate(["neutral", "eyebrow"], frames=5_000)
    monkeypatch.undo()
    monkeypatch.setattr(fm, "motions", lambda *a: runs.append(1) or real_motions(*a))
    with pytest.raises(OutputError, match="over the 4 GiB limit of the GLB format"):
        fm.generate_to(tmp_path / "long.glb", ["neutral", "eyebrow"] * 550, frames=31, format="glb-frames")
    assert runs == [] and list(tmp_path.iterdir()) == []


def test_bad_fps_is_refused_before_any_work(fm, tmp_path):
    for fps in (float("inf"), 1e-300, 1e-40, 1e300):
        for call in (lambda f=fps: fm.generate(["neutral", "eyebrow"], fps=f),
                     lambda f=fps: fm.generate_to(tmp_path / "a.glb", ["neutral", "eyebrow"], fps=f),
                     lambda f=fps: fm.transfer_to(tmp_path / "b.glb", np.zeros((3, 68, 3)), fps=f)):
            with pytest.raises(InputError, match="fps must be a finite number from 0.01 to 1000"):
                call()
    assert list(tmp_path.iterdir()) == []


def test_writer_as_context_manager_commits_or_leaves_nothing(tmp_path):
    seq = _seq(4)
    info = writers.SequenceInfo.of(seq)
    for name in ("a.npz", "a.glb", "a"):
        with pytest.raises(RuntimeError), writers.open_writer(tmp_path / "x" / "y" / name, info=info) as w:
            w.add(seq)
            raise RuntimeError("stop")
        assert not (tmp_path / "x").exists()
        with writers.open_writer(tmp_path / "x" / "y" / name, info=info) as w:
            w.add(seq)
        assert sorted(os.listdir(tmp_path / "x" / "y")) == [name]
        (tmp_path / "x").rename(tmp_path / f"done-{name}")


def test_small_results_skip_the_memory_check_and_large_ones_do_not(monkeypatch):
    from facemotion_runtime import limits

    reads = []
    monkeypatch.setattr(limits, "available_memory", lambda: reads.append(1) or 1 << 20)
    limits.check_memory(limits.UNCHECKED_BYTES - 1, "a short transition", "-")  # not read, not refused
    assert reads == []
    with pytest.raises(InputError, match="more than the 0.0 GiB available"):
        limits.check_memory(limits.UNCHECKED_BYTES, "a long sequence", "stream it")
    assert reads == [1]
