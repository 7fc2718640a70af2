"""Reducers: scikit-learn's estimator checks, scalars passed through, and the numpy encoder."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.utils.estimator_checks import parametrize_with_checks

from ladpipe.learn.autoencoder import Autoencoder
from ladpipe.learn.encode import encode
from ladpipe.learn.reducers import FullScan, NoScan, ScanPCA, SubSample
from ladpipe.learn.registry import REDUCERS, make_reducer


@parametrize_with_checks([FullScan(), SubSample(n_bins=2), NoScan(n_scan=1), ScanPCA(variance=0.9),
                          Autoencoder(n_components=2, epochs=2, batch_size=16)])
def test_sklearn_contract(estimator: object, check: object) -> None:
    check(estimator)  # type: ignore[operator]


def _data(n: int = 80, n_scan: int = 24, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.hstack([np.abs(rng.normal(size=(n, n_scan))), rng.normal(size=(n, 3))])


@pytest.mark.parametrize("name", list(REDUCERS))
def test_every_registered_reducer_keeps_the_scalars(name: str) -> None:
    X = _data()
    red = make_reducer(name, 24, 0)
    if isinstance(red, Autoencoder):
        red.set_params(epochs=2)
    Z = red.fit(X).transform(X)
    assert Z.shape[0] == X.shape[0]
    np.testing.assert_array_equal(Z[:, -3:], X[:, -3:])


def test_registry_has_the_papers_fourteen_rows() -> None:
    assert len(REDUCERS) == 14
    assert {"FullScan", "NoScan", "SubSamp16", "PCA99", "Autoenc4"} <= set(REDUCERS)


def test_subsample_is_uniform_around_the_circle() -> None:
    red = SubSample(n_bins=4, n_scan=360).fit(np.zeros((2, 362)))
    np.testing.assert_array_equal(red.indices_, [0, 90, 180, 270])
    assert SubSample(n_bins=500, n_scan=360).fit(np.zeros((2, 360))).indices_.size == 360


def test_noscan_and_fullscan_widths() -> None:
    X = _data()
    assert NoScan(n_scan=24).fit_transform(X).shape[1] == 3
    np.testing.assert_array_equal(FullScan(n_scan=24).fit_transform(X), X)


def test_pca_keeps_enough_components_for_the_share() -> None:
    rng = np.random.default_rng(1)
    latent = rng.normal(size=(200, 3)) * np.array([5.0, 2.0, 1.0])
    scan = latent @ rng.normal(size=(3, 30)) + 0.01 * rng.normal(size=(200, 30))
    X = np.hstack([scan, rng.normal(size=(200, 1))])
    low, high = ScanPCA(0.5, n_scan=30).fit(X), ScanPCA(0.99, n_scan=30).fit(X)
    assert low.components_.shape[0] < high.components_.shape[0] <= 3
    assert high.explained_variance_ratio_.sum() >= 0.99
    expected = (scan - scan.mean(0)) @ high.components_.T
    np.testing.assert_allclose(high.transform(X)[:, :-1], expected)


def test_autoencoder_is_deterministic_and_numpy_encode_matches() -> None:
    X = _data(n=120)
    a = Autoencoder(n_components=4, hidden=(8,), n_scan=24, epochs=5, random_state=3).fit(X)
    b = clone(a).fit(X)
    np.testing.assert_array_equal(a.transform(X), b.transform(X))
    code = encode(X[:, :24], a.weights_, a.biases_, a.scale_)
    np.testing.assert_allclose(a.transform(X)[:, :4], code)
    assert [w.shape for w in a.weights_] == [(24, 8), (8, 4)]
    assert all(isinstance(w, np.ndarray) and w.dtype == np.float64 for w in a.weights_ + a.biases_)
    c = Autoencoder(n_components=4, hidden=(8,), n_scan=24, epochs=5, random_state=4).fit(X)
    assert not np.array_equal(a.transform(X), c.transform(X))


def test_autoencoder_learns_to_reconstruct() -> None:
    rng = np.random.default_rng(0)
    latent = rng.random((400, 2))
    scan = 0.2 + 0.6 * (latent @ rng.random((2, 20))) / 2
    X = np.hstack([scan, np.zeros((400, 1))])
    short = Autoencoder(n_components=4, n_scan=20, epochs=1, sparsity=0.0, l2=0.0).fit(X)
    long = Autoencoder(n_components=4, n_scan=20, epochs=60, sparsity=0.0, l2=0.0).fit(X)
    err_short = np.mean((short.reconstruct(scan) - scan) ** 2)
    err_long = np.mean((long.reconstruct(scan) - scan) ** 2)
    assert err_long < 0.5 * err_short


def test_autoencoder_state_round_trip() -> None:
    X = _data()
    a = Autoencoder(n_components=3, hidden=(6,), n_scan=24, epochs=2).fit(X)
    b = Autoencoder(n_components=3, hidden=(6,), n_scan=24).set_state(a.state())
    np.testing.assert_array_equal(a.transform(X), b.transform(X))
