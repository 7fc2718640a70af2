"""The runtime's GP standard deviation: the exported L^-1 re-blocked at load, exact against the learner; and the
runtime pinning numpy's BLAS to one thread when it is the first to load numpy."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from typing import Any

import numpy as np
import pytest

from ladpipe.errors import VerificationError
from ladpipe.runtime import BLAS_THREAD_VARS, ops


def _fitted(n: int) -> tuple[Any, np.ndarray]:
    from ladpipe.learn.gp import GaussianProcess

    rng = np.random.default_rng(5)
    X = rng.uniform(-2.0, 2.0, size=(n, 4))
    y = np.sin(X[:, 0]) + 0.3 * X[:, 1] * X[:, 2] + rng.normal(0.0, 0.02, n)
    return GaussianProcess(kernel="matern32", ard=True, n_restarts=0, max_iter=10, random_state=0).fit(X, y), X


def test_reblocked_std_matches_the_learner_one_tick_and_in_batches() -> None:
    from ladpipe.artifacts.convert import convert_model

    gp, X = _fitted(700)  # two of the artifact's 512-row blocks
    ((spec, arrays),) = convert_model(gp, X.shape[1])
    head = ops.GaussianProcess(spec, arrays)
    assert spec["std_blocks"] == 2
    assert [B.shape[0] for B in head.blocks] == [512, 188] and all(B.dtype == np.float64 for B in head.blocks)
    n = X.shape[0]
    assert sum(B.size for B in head.blocks) < n * (n + 512) / 2  # each block is cut at its own last row
    fine = ops.std_blocks([arrays["linv_000"], arrays["linv_001"]], n, np.float64, 128)
    assert [B.shape[0] for B in fine] == [128] * 4 + [128, 60] and sum(B.size for B in fine) < n * (n + 128) / 2
    query = X[:40] + 0.05  # near the data, where prior - |v|^2 cancels most
    _, want = gp.predict(query, return_std=True)
    _, batch = head(query, True)
    one = np.array([head(q[None, :], True)[1][0, 0] for q in query])
    assert batch is not None
    np.testing.assert_allclose(batch[:, 0], want, rtol=1e-7)
    np.testing.assert_allclose(one, want, rtol=1e-7)
    assert want.max() < 0.2 * np.sqrt(gp.signal_var_) * gp.y_scale_  # well-determined points: |v|^2 ~ prior


def test_an_exported_projected_gp_predicts_as_the_learner() -> None:
    """A GP conditioned on 1,500 rows through 400 inducing points: the runtime's mean and exact std are the
    estimator's, and the bounded std takes the exact std's fallback decisions."""
    from ladpipe.artifacts.convert import convert_model
    from ladpipe.learn.gp import GaussianProcess

    rng = np.random.default_rng(6)
    X = rng.uniform(-2.0, 2.0, size=(1500, 4))
    y = np.sin(X[:, 0]) + 0.3 * X[:, 1] * X[:, 2] + rng.normal(0.0, 0.05, 1500)
    gp = GaussianProcess(kernel="matern32", ard=True, n_restarts=0, max_iter=10, random_state=0).fit(
        X[:400], y[:400])
    gp.condition(X, y)
    ((spec, arrays),) = convert_model(gp, X.shape[1])
    head = ops.GaussianProcess(spec, arrays)
    assert head.X_train.shape == (400, 4) and spec["std_blocks"] == 1 and spec["eig_floor"] > 0
    query = np.vstack([X[400:440] + 0.05, rng.uniform(-6.0, 6.0, size=(40, 4))])  # near the data and far
    want_mean, want_std = gp.predict(query, return_std=True)
    mean, std = head(query, True)
    one = np.array([head(q[None, :], True)[1][0, 0] for q in query])
    assert std is not None
    np.testing.assert_allclose(mean[:, 0], want_mean, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(std[:, 0], want_std, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(one, want_std, rtol=1e-7, atol=1e-12)
    prior = float(head.prior_std()[0])
    for share in np.quantile(want_std / prior, [0.1, 0.5, 0.9]):  # each limit: some rows on either side
        _, bounded = head(query, True, float(share))
        assert bounded is not None and np.all(bounded[:, 0] >= want_std * (1 - 1e-7))  # never understates
        np.testing.assert_array_equal(bounded[:, 0] > share * prior, want_std > share * prior)


def test_an_l_inverse_that_is_not_lower_triangular_is_refused() -> None:
    L = np.tril(np.random.default_rng(0).uniform(0.1, 1.0, (300, 300)))
    blocks = [np.ascontiguousarray(L[s : s + 100, : s + 100]) for s in range(0, 300, 100)]
    got = ops.std_blocks(blocks, 300, np.float64, rows=32)
    k = np.random.default_rng(1).normal(size=300)
    v = np.concatenate([B @ k[: B.shape[1]] for B in got])
    np.testing.assert_allclose(v, L @ k, rtol=1e-12)
    bad = [b.copy() for b in blocks]
    bad[1][10, 150] = 1.0  # above the diagonal (row 110)
    with pytest.raises(VerificationError, match="above the diagonal"):
        ops.std_blocks(bad, 300, np.float64, rows=32)
    with pytest.raises(VerificationError, match="lower-triangular row block"):
        ops.std_blocks([blocks[0][:, :50], *blocks[1:]], 300, np.float64)


_THREADS = (
    "import {first}; import ladpipe.runtime, json; from threadpoolctl import threadpool_info; "
    "print(json.dumps([i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas']))"
)


@pytest.mark.parametrize(
    ("first", "env", "want"),
    [("sys", {}, 1), ("sys", {"OPENBLAS_NUM_THREADS": "2"}, 2), ("numpy", {}, None)],
    ids=["runtime-first", "caller-setting-kept", "numpy-already-loaded"],
)
def test_runtime_pins_blas_to_one_thread_when_it_loads_numpy(
    first: str, env: dict[str, str], want: int | None
) -> None:
    base = {k: v for k, v in os.environ.items() if k not in BLAS_THREAD_VARS}
    done = subprocess.run([sys.executable, "-c", _THREADS.format(first=first)], capture_output=True, text=True,
                          env={**base, **env}, check=True)
    threads = json.loads(done.stdout)
    assert threads, "numpy's BLAS is visible to threadpoolctl"
    if want is None:  # numpy loaded first: its own default (a thread per core) stands
        assert all(t == os.cpu_count() for t in threads) or os.cpu_count() == 1
    else:
        assert all(t == want for t in threads)
