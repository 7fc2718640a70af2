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
