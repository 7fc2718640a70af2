"""Scores and block-bootstrap intervals."""

from __future__ import annotations

import numpy as np
import pytest

from ladpipe.learn.evaluate import block_bootstrap_ci, grid_rate_hz, relative_improvement, rmse, rmse_by


def test_rmse_and_groups() -> None:
    y = np.array([0.0, 0.0, 1.0, 1.0])
    p = np.array([1.0, 1.0, 1.0, 1.0])
    assert rmse(y, p) == pytest.approx(np.sqrt(0.5))
    assert rmse_by(y, p, np.array(["a", "a", "b", ""])) == {"a": 1.0, "b": 0.0}


def test_block_bootstrap_interval_brackets_the_estimate() -> None:
    rng = np.random.default_rng(0)
    n = 400
    y = np.zeros(n)
    p = np.convolve(rng.normal(size=n + 9), np.ones(10) / 10, mode="valid")  # autocorrelated errors
    session = np.array(["s"] * n)
    t = np.arange(n, dtype=np.int64)
    lo, hi = block_bootstrap_ci(y, p, session, t, block=40, resamples=300, seed=0)
    assert lo < rmse(y, p) < hi
    lo1, hi1 = block_bootstrap_ci(y, p, session, t, block=1, resamples=300, seed=0)
    assert hi1 - lo1 < hi - lo  # ignoring autocorrelation gives too narrow an interval


def test_rate_and_relative_improvement() -> None:
    t = np.arange(10, dtype=np.int64) * 250_000_000
    assert grid_rate_hz(t, np.array(["a"] * 10)) == pytest.approx(4.0)
    assert relative_improvement(0.8, 1.0) == pytest.approx(0.2)
    assert np.isnan(relative_improvement(0.8, float("nan")))
