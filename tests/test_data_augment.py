"""Transition augmentation (paper Sec. 4.1): cuts, geodesic interpolants, prototypes, selection, npz."""

from __future__ import annotations

import numpy as np
import pytest
from facemotion_runtime import sphere
from facemotion_runtime.errors import InputError, LabelError
from facemotion_runtime.motion import landmark_track
from facemotion_runtime.normalise import normalise

from training.data.augment import (
    augment,
    augmented_transitions,
    find_apex,
    format_counts,
    prototype_scores,
    real_transitions,
    select_closest,
)
from training.data.dataset import FaceData, Take
from training.data.transitions import Transitions

LABELS = ["neutral", "bareteeth", "eyebrow", "mouth_open", "high_smile"]
K = 68


def make_landmark_data(n_subjects: int = 4, labels: list[str] = LABELS, frames: int = 37, seed: int = 0,
                       apex_known: bool = False) -> tuple[FaceData, dict]:
    """Landmark-only takes (the 'mesh' is the 68 landmarks): smooth per-label displacement fields, each of
    whose components ramps up with its own timing exponent, so neutral->apex paths are curved."""
    rng = np.random.default_rng(seed)
    base = rng.normal(size=(K, 3)) * [40.0, 50.0, 20.0]
    comps = {lab: rng.normal(size=(3, K, 3)) * 3.0 for lab in labels[1:]}  # 3 components per label
    expos = {lab: rng.uniform(0.5, 2.0, size=3) for lab in labels[1:]}
    neutrals, takes, apexes = {}, [], {}
    for s in range(n_subjects):
        name = f"subj{s:02d}"
        neutral = base * rng.uniform(0.9, 1.1) + rng.normal(size=(K, 3)) * 2.0 + rng.normal(size=3) * 10
        neutrals[name] = neutral.astype(np.float32)
        for lab in labels[1:]:
            apex = int(rng.integers(10, frames - 10))
            t = np.arange(frames)
            env = np.where(t <= apex, t / apex, (frames - 1 - t) / (frames - 1 - apex))  # 0 -> 1 -> 0
            gain = rng.uniform(0.8, 1.2)
            w = env[:, None] ** expos[lab][None, :] * gain  # (T, 3)
            verts = neutral + np.tensordot(w, comps[lab], axes=(1, 0))
            takes.append(Take(name, lab, verts.astype(np.float32), apex if apex_known else None))
            apexes[(name, lab)] = apex
    faces = np.array([[0, 1, 2]], dtype=np.int64)
    return FaceData(faces, np.arange(K), neutrals, takes, "mm", "test"), apexes


@pytest.fixture(scope="module")
def data():
    return make_landmark_data()


@pytest.fixture(scope="module")
def full(data):
    return augment(data[0], LABELS, keep_fraction=1.0, progress=False)


def _norm_track(d: FaceData, take: Take) -> np.ndarray:
    f = normalise(d.neutrals[take.subject][d.landmarks].astype(np.float64))
    return (take.vertices[:, d.landmarks].astype(np.float64) - f.centre) / f.scale


def test_apex_detection_and_real_cuts(data):
    d, apexes = data
    for take in d.takes[:6]:
        assert find_apex(take.vertices, d.neutrals[take.subject]) == apexes[(take.subject, take.label)]
    real, apex_of = real_transitions(d, LABELS)
    assert len(real) == 2 * len(d.takes) and set(real.origin) == {"real"}
    take = d.takes[5]
    x = LABELS.index(take.label)
    track = _norm_track(d, take)
    i_on = np.flatnonzero((real.subject == take.subject) & (real.start == 0) & (real.end == x))[0]
    i_off = np.flatnonzero((real.subject == take.subject) & (real.start == x) & (real.end == 0))[0]
    ap = apexes[(take.subject, take.label)]
    np.testing.assert_allclose(real.tracks[i_on, [0, -1]], track[[0, ap]], atol=1e-6)
    np.testing.assert_allclose(real.tracks[i_off, [0, -1]], track[[ap, -1]], atol=1e-6)
    np.testing.assert_allclose(apex_of[(take.subject, take.label)], track[ap])
    # an explicit apex (take.apex or the override) wins over detection
    over, _ = real_transitions(d, LABELS, apexes={(take.subject, take.label): 3})
    np.testing.assert_allclose(over.tracks[i_on, -1], track[3], atol=1e-6)
    # the stored motion replays the track from its first frame
    rep = landmark_track((real.unit[i_on].astype(np.float64), float(real.amplitude[i_on])), real.tracks[i_on, 0],
                         reference=real.neutral[take.subject])
    np.testing.assert_allclose(rep, real.tracks[i_on], atol=2e-5)


def test_geodesic_endpoints_are_the_apexes(data, full):
    d, apexes = data
    aug = full.take(full.origin == "augmented")
    assert aug.tracks.shape == (len(aug), 30, K, 3) and aug.unit.shape == (len(aug), 29, K, 3)
    assert aug.tracks.dtype == np.float32 and aug.start.dtype == np.int64
    np.testing.assert_allclose(sphere.norm(aug.unit.astype(np.float64)), 1.0, atol=1e-5)
    for take_a in d.takes[:4]:
        for take_b in d.takes[:4]:
            if take_a is take_b:
                continue
            a, b = LABELS.index(take_a.label), LABELS.index(take_b.label)
            i = np.flatnonzero((aug.subject == take_a.subject) & (aug.start == a) & (aug.end == b))
            assert len(i) == 1
            tr = aug.tracks[i[0]].astype(np.float64)
            apex_a = _norm_track(d, take_a)[apexes[(take_a.subject, take_a.label)]]
            apex_b = _norm_track(d, take_b)[apexes[(take_b.subject, take_b.label)]]
            scale = np.linalg.norm(apex_a)  # ~1: the normalised frame
            assert np.abs(tr[0] - apex_a).max() < 1e-6 * scale and np.abs(tr[-1] - apex_b).max() < 1e-6 * scale
            # interior frames leave the straight line between the apexes (the motions are curved)
            lin = apex_a + np.linspace(0, 1, 30)[:, None, None] * (apex_b - apex_a)
            assert np.abs(tr[1:-1] - lin[1:-1]).max() > 1e-3
            # B -> A is A -> B reversed
            j = np.flatnonzero((aug.subject == take_a.subject) & (aug.start == b) & (aug.end == a))[0]
            np.testing.assert_allclose(aug.tracks[j], tr[::-1], atol=1e-6)


def test_counts_prototypes_and_mm(data, full):
    d, apexes = data
    n_sub, n_lab = len(d.subjects), len(LABELS) - 1
    counts = full.counts()
    for x in LABELS[1:]:
        assert counts[("neutral", x)] == n_sub and counts[(x, "neutral")] == n_sub
    for a in LABELS[1:]:
        for b in LABELS[1:]:
            assert counts.get((a, b), 0) == (n_sub if a != b else 0)
    assert len(full) == 2 * n_sub * n_lab + n_sub * n_lab * (n_lab - 1)
    assert ("neutral", "neutral") not in counts and "augmented" in format_counts(full)
    # prototypes: mean apex displacement from the normalised neutral, neutral row zero
    assert full.prototypes.shape == (len(LABELS), K, 3) and np.all(full.prototypes[0] == 0)
    for lab in LABELS[1:]:
        disp = []
        for take in d.takes:
            if take.label == lab:
                tr = _norm_track(d, take)
                disp.append(tr[apexes[(take.subject, lab)]] - tr[0])  # tr[0] is the normalised neutral
        np.testing.assert_allclose(full.prototypes[LABELS.index(lab)], np.mean(disp, axis=0), atol=1e-6)
    # mapping back to mm recovers the face
    take = d.takes[0]
    i = np.flatnonzero((full.subject == take.subject) & (full.start == 0) & (full.end == LABELS.index(take.label)))[0]
    np.testing.assert_allclose(full.tracks_mm()[i, -1], take.vertices[apexes[(take.subject, take.label)]], atol=1e-3)


def test_selection_keeps_the_closest_fraction(data):
    d, _ = data
    real, _ = real_transitions(d, LABELS)
    aug = augmented_transitions(real, progress=False)
    score = prototype_scores(aug)
    for frac, expect in ((0.5, 2), (0.25, 1), (0.6, 3)):  # 4 subjects per pair, rounded up
        kept = select_closest(aug, frac)
        assert all(n == expect for n in kept.counts().values()) and len(kept.counts()) == len(aug.counts())
        ks = prototype_scores(kept)
        for (a, b) in aug.counts():
            ia, b_ = LABELS.index(a), LABELS.index(b)
            all_s = np.sort(score[(aug.start == ia) & (aug.end == b_)])
            np.testing.assert_allclose(np.sort(ks[(kept.start == ia) & (kept.end == b_)]), all_s[:expect])
    glob = select_closest(aug, 0.3, per_pair=False)
    assert len(glob) == int(np.ceil(0.3 * len(aug)))
    assert prototype_scores(glob).max() <= np.sort(score)[len(glob) - 1] + 1e-12
    with pytest.raises(ValueError, match="keep_fraction"):
        select_closest(aug, 0.0)
    out = augment(d, LABELS, keep_fraction=0.5, seed=1, progress=False)
    assert int(np.sum(out.origin == "augmented")) == len(aug) // 2 and int(np.sum(out.origin == "real")) == len(real)
    again = augment(d, LABELS, keep_fraction=0.5, seed=1, progress=False)
    np.testing.assert_array_equal(out.tracks, again.tracks)  # deterministic


def test_npz_round_trip_and_errors(tmp_path, full):
    p = full.save(tmp_path / "t.npz")
    back = Transitions.load(p)
    assert back.labels == full.labels and len(back) == len(full)
    for f in ("start", "end", "tracks", "unit", "amplitude", "subject", "origin", "prototypes"):
        np.testing.assert_array_equal(getattr(back, f), getattr(full, f))
    for s in full.neutral:
        np.testing.assert_array_equal(back.neutral[s], full.neutral[s])
        np.testing.assert_array_equal(back.centre[s], full.centre[s])
        assert back.scale[s] == full.scale[s]
    np.testing.assert_allclose(back.tracks_mm(), full.tracks_mm())
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="not a transitions file"):
        Transitions.load(tmp_path / "bad.npz")
    with pytest.raises(InputError, match="does not exist"):
        Transitions.load(tmp_path / "missing.npz")
    d, _ = make_landmark_data(2, frames=25)
    with pytest.raises(LabelError, match="start with 'neutral'"):
        augment(d, LABELS[1:] + ["neutral"], progress=False)


def test_cross_subject_plays_other_subjects_motions(data):
    d, _ = data
    real, _ = real_transitions(d, LABELS)
    cross = augmented_transitions(real, progress=False, cross_subject=True)
    n_sub = len(d.subjects)
    assert set(cross.counts().values()) == {n_sub * n_sub}
    # subject 0 plays subject 1's (bareteeth, eyebrow): its ends are subject 1's apex displacements
    # (normalised) added to subject 0's normalised neutral
    a, b = LABELS.index("bareteeth"), LABELS.index("eyebrow")
    on = {x: np.flatnonzero((real.subject == "subj01") & (real.start == 0) & (real.end == x))[0] for x in (a, b)}
    rows = np.flatnonzero((cross.subject == "subj00") & (cross.start == a) & (cross.end == b))
    want0 = real.neutral["subj00"] + real.tracks[on[a], -1] - real.tracks[on[a], 0]
    want1 = real.neutral["subj00"] + real.tracks[on[b], -1] - real.tracks[on[b], 0]
    hit = [i for i in rows if np.abs(cross.tracks[i, 0] - want0).max() < 1e-5]
    assert len(hit) == 1 and np.abs(cross.tracks[hit[0], -1] - want1).max() < 1e-5
    own = augmented_transitions(real, progress=False)
    mine = np.flatnonzero((own.subject == "subj00") & (own.start == a) & (own.end == b))[0]
    assert np.any([np.abs(cross.tracks[i] - own.tracks[mine]).max() < 1e-6 for i in rows])  # own pair included
    kept = augment(d, LABELS, keep_fraction=0.25, cross_subject=True, progress=False)
    assert int(np.sum(kept.origin == "augmented")) == len(cross) // 4

@pytest.mark.slow
def test_against_synthesised_truth_on_ict(ict_dir):
    """Augmented transitions of ICT-FaceKit subjects hit the true apex ends and stay near the true path."""
    pytest.importorskip("training.data.synth.generate", reason="the synthesiser is not in this checkout")
    from training.data.augment_eval import compare, synth_landmark_data
    from training.data.rig_files import load_ict_rig

    labels = ["neutral", "eyebrow", "mouth_open", "high_smile"]
    data, truth = synth_landmark_data(load_ict_rig(), 2, labels, progress=False)
    aug = augment(data, labels, keep_fraction=1.0, progress=False)
    res = compare(aug, truth)
    assert res["pairs_compared"] == 2 * 3 * 2
    # both ends are the subject's apexes: frame error is at most a fraction of the apex-to-apex distance
    assert res["augmented_frame"]["mean"] < 0.35 * res["apex_distance"]["mean"]
    mm = aug.tracks_mm()
    for take in truth.takes:
        i = np.flatnonzero((aug.subject == take.subject) & (aug.start == labels.index(take.label))
                           & (aug.end == labels.index(take.end_label)))[0]
        ends = np.linalg.norm(mm[i, [0, -1]] - take.vertices[[0, -1]], axis=-1).mean()
        assert ends < 0.3  # mm: synthesiser noise (0.05 mm per vertex) and the take's first-frame noise


def test_command_line_writes_the_training_set(tmp_path, data):
    from training.data.augment import main

    data = data[0]
    src = data.save(tmp_path / "data.npz")
    out = tmp_path / "trans.npz"
    assert main(["--data", str(src), "--out", str(out), "--keep", "0.5"]) == 0
    back = Transitions.load(out)
    direct = augment(data, ["neutral"] + [x for x in data.labels if x != "neutral"], 0.5, 0, progress=False)
    assert len(back) == len(direct) and back.labels == direct.labels
    np.testing.assert_allclose(np.sort(back.amplitude), np.sort(direct.amplitude), rtol=1e-6)
    assert main(["--data", str(tmp_path / "missing.npz"), "--out", str(out)]) == 2
