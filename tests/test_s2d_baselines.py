"""S2D-Dec baselines (PCA-k, DL-3DMM, Neural3DMM) and the error statistics, on the toy face set."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from training.s2d.baselines import DL3DMM, PCA3DMM
from training.s2d.baselines._linear import LinearLandmarkModel
from training.s2d.frames import frame_set
from training.s2d.metrics import ErrorStats, evaluate_method
from training.s2d.protocols import identity_folds
from training.toy import toy_data


@pytest.fixture(scope="module")
def split():
    return identity_folds(toy_data(subjects=8, labels=5, frames=10, subdivisions=3), 4)[0]


class Zero:
    def predict(self, lm, neutrals):
        return np.zeros((len(lm), neutrals.shape[1], 3), np.float32)


def test_tikhonov_fit_matches_augmented_least_squares():
    rng = np.random.default_rng(0)
    k, n = 12, 80
    lms = np.sort(rng.choice(n, 68, replace=False))
    model = LinearLandmarkModel(rng.normal(size=n * 3).astype(np.float32), rng.normal(size=(k, n * 3)).astype(np.float32),
                                rng.uniform(0.5, 3.0, k), lms, lam=0.7)
    y = rng.normal(size=(3, 68, 3))
    a = model.basis[:, model.rows].astype(np.float64)
    target = y.reshape(3, -1) - model.mean[model.rows]
    # min ||c A - t||^2 + lam ||c / sigma||^2 as one stacked least-squares system per frame
    stacked = np.vstack([a.T, np.sqrt(0.7) * np.diag(1 / np.sqrt(model.prior_var))])
    want = np.stack([np.linalg.lstsq(stacked, np.r_[t, np.zeros(k)], rcond=None)[0] for t in target])
    np.testing.assert_allclose(model.coefficients(y), want, rtol=1e-6, atol=1e-8)


def test_pca_recovers_in_span_frames_and_beats_zero_on_unseen_subjects(split):
    fs_train, fs_test = frame_set(split.train), frame_set(split.test)
    pca = PCA3DMM(38).fit(split.train)
    assert pca.n_components_ <= len(fs_train) - 1 and pca.k99_ is not None and pca.k99_ <= pca.n_components_
    pred = pca.predict(fs_train.landmark[:20], fs_train.neutral_of(slice(0, 20)))
    assert pred.shape == fs_train.dense[:20].shape
    train_err = ErrorStats(fs_train.neutrals.shape[1]).add(pred, fs_train.dense[:20]).mean
    test_err = evaluate_method(pca, fs_test).mean
    zero_err = evaluate_method(Zero(), fs_test).mean
    assert train_err < 0.1 * evaluate_method(Zero(), fs_train).mean
    assert test_err < 0.3 * zero_err
    # k is capped at the number of training frames minus one (and the numerical rank)
    big = PCA3DMM(10_000).fit(split.train)
    assert pca.n_components_ <= big.n_components_ <= len(fs_train) - 1


def test_dictionary_3dmm_is_sparse_and_fits(split):
    fs_test = frame_set(split.test)
    dl = DL3DMM(n_atoms=24, max_iter=2).fit(split.train)
    assert dl.model.basis.shape == (24, fs_test.dense.shape[1] * 3)
    norms = np.linalg.norm(dl.model.basis, axis=1)  # sklearn keeps each atom in the unit ball (norm <= 1)
    assert norms.max() <= 1.0 + 1e-5 and np.median(norms) > 1.0 - 1e-3 and norms.min() > 0.9
    assert 0 < dl.sparsity_ < 1 and dl.retained_ > 0.99
    assert evaluate_method(dl, fs_test).mean < 0.6 * evaluate_method(Zero(), fs_test).mean


def test_neural3dmm_trains_and_uses_the_neutral(split):
    from training.s2d.baselines.neural3dmm import Neural3DMM

    torch.set_num_threads(1)
    fs_test = frame_set(split.test)
    net = Neural3DMM(epochs=100, max_steps=150, lr=3e-3, progress=False, enc=(4, 8, 8, 8), dec=(8, 8, 8, 8, 4))
    net.fit(split.train)
    err = evaluate_method(net, fs_test).mean
    assert err < 0.6 * evaluate_method(Zero(), fs_test).mean
    lm = fs_test.landmark[:2]
    a = net.predict(lm, fs_test.neutrals[[0, 0]])
    b = net.predict(lm, fs_test.neutrals[[0, 1]])
    assert a.shape == (2, fs_test.dense.shape[1], 3)
    np.testing.assert_allclose(a[0], b[0], atol=1e-5)  # same neutral -> same output, batch-independent
    assert np.abs(a[1] - b[1]).max() > 1e-4  # a different face changes the decoded displacement


def test_error_stats_pool_like_a_direct_computation():
    rng = np.random.default_rng(1)
    pred, gt = rng.normal(size=(2, 7, 50, 3)).astype(np.float32)
    e = np.linalg.norm(pred - gt, axis=-1)
    st = ErrorStats(50).add(pred[:3], gt[:3]).merge(ErrorStats(50).add(pred[3:], gt[3:]))
    assert st.count == e.size and st.frames == 7
    assert st.mean == pytest.approx(e.mean(), rel=1e-6) and st.std == pytest.approx(e.std(), rel=1e-5)
    np.testing.assert_allclose(st.vertex_mean(), e.mean(0), rtol=1e-6)
    x, frac = st.cumulative()
    assert np.all(np.diff(frac) >= 0) and frac[-1] == pytest.approx(1.0)
    assert np.interp(np.median(e), x, frac) == pytest.approx(0.5, abs=0.03)
