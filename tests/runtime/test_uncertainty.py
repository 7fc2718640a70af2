"""The chair's uncertainty fallback and the GP's bounded std: the bounds hold the exact variance anywhere, the
decision they take is the exact one, the policy falls back far from the data and assists near it, the eigen
arrays are verified, and an artifact from before them loads with the exact std and no fallback."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ladpipe.errors import UsageError, VerificationError
from ladpipe.io import write_npz
from ladpipe.runtime import AssistPolicy, Command, Gaze, Observation, Scan, ops
from ladpipe.runtime.format import content_hash
from ladpipe.runtime.manifest import manifest_schema, schema_problems
from ladpipe.runtime.policy import load_arrays

T = 10_000_000_000


@pytest.fixture(scope="module", params=["exact", "projected"])
def head(request: pytest.FixtureRequest) -> ops.GaussianProcess:
    """A GP head fitted on 300 weighted rows (two noise levels on the diagonal) in 3 dimensions; ``projected``:
    its hyper-parameters and 300 inducing points from 300 of 900 rows, conditioned on all 900."""
    from ladpipe.artifacts.convert import convert_model
    from ladpipe.learn.gp import GaussianProcess

    rng = np.random.default_rng(11)
    n = 300 if request.param == "exact" else 900
    X = rng.uniform(-1.0, 1.0, size=(n, 3))
    y = np.sin(2 * X[:, 0]) + X[:, 1] * X[:, 2] + rng.normal(0.0, 0.05, n)
    w = np.where(rng.uniform(size=n) < 0.3, 2.0, 1.0)
    gp = GaussianProcess(kernel="matern32", n_restarts=0, max_iter=10, random_state=0).fit(
        X[:300], y[:300], sample_weight=w[:300])
    if request.param == "projected":
        gp.condition(X, y, w)
        assert gp.sparse_
    ((spec, arrays),) = convert_model(gp, 3)
    assert arrays["eig_vectors"].shape == (256, 300)
    A = gp.L_ @ gp.L_.T  # the floor holds every eigenvalue of A (kernel plus noise only for the exact GP)
    assert 0 < spec["eig_floor"] <= float(np.linalg.eigvalsh(A)[0])
    if request.param == "exact":
        assert spec["eig_floor"] <= float(np.min(gp.train_noise_))
    return ops.GaussianProcess(spec, arrays)


def _queries(head: ops.GaussianProcess, seed: int, distance: float) -> np.ndarray:
    """Rows at ``distance`` (in lengthscales) from random training rows, in random directions."""
    rng = np.random.default_rng(seed)
    base = head.X_train[rng.integers(0, head.X_train.shape[0], 8)]
    step = rng.normal(size=base.shape)
    step /= np.linalg.norm(step, axis=1, keepdims=True)
    out: np.ndarray = base + distance * step * head.lengthscale
    return out


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), distance=st.floats(0.0, 50.0), r=st.sampled_from([0, 1, 64, 200, 256]))
def test_the_bounds_hold_the_exact_variance(head: ops.GaussianProcess, seed: int, distance: float, r: int) -> None:
    K = head.cross_kernel(_queries(head, seed, distance))
    exact = head.exact_var(K)
    lo, hi = head.var_bounds(K, r)
    slack = ops.DECISION_MARGIN * head.prior_var / 100  # rounding stays far inside the decision margin
    assert np.all(lo <= exact + slack) and np.all(exact <= hi + slack)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), distance=st.floats(0.0, 50.0), share=st.floats(0.01, 1.0))
def test_the_bounded_decision_is_the_exact_one(
    head: ops.GaussianProcess, seed: int, distance: float, share: float
) -> None:
    X = _queries(head, seed, distance)
    K = head.cross_kernel(X)
    limit = share**2 * head.prior_var
    exact = head.exact_var(K)
    bounded, used = head.bounded_var(K, limit)
    np.testing.assert_array_equal(bounded > limit, exact > limit)
    assert np.all(bounded >= exact - ops.DECISION_MARGIN * head.prior_var / 100)  # never understates
    exact_rows = [head.exact_var(K[i : i + 1])[0] for i in np.flatnonzero(used < 0)]  # a tick is one row
    np.testing.assert_array_equal(bounded[used < 0], exact_rows)  # the exact path is the exact value
    _, std = head(X, True, share)  # the head's std decides the same, in std units
    limit_std = share * head.prior_std()[0]
    assert std is not None
    np.testing.assert_array_equal(std[:, 0] > limit_std, np.sqrt(exact) * head.y_scale[0] > limit_std)


def test_the_exact_path_decides_near_the_limit(head: ops.GaussianProcess) -> None:
    X = _queries(head, 3, 0.5)[:1]  # one tick
    K = head.cross_kernel(X)
    exact = head.exact_var(K)
    limit = float(exact[0])  # right on the limit: no bound can decide it
    bounded, used = head.bounded_var(K, limit)
    assert used[0] == -1 and bounded[0] == exact[0]
    _, std_exact = head(X, True, None)  # without a limit every std is exact
    assert std_exact is not None
    np.testing.assert_array_equal(std_exact[:, 0], np.sqrt(exact) * head.y_scale[0])


# ------------------------------------------------------------------------------------------------ end to end
@pytest.fixture(scope="module")
def gp_pipeline() -> tuple[Any, dict[str, Any]]:
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import StandardScaler

    from ladpipe.artifacts.example import example_problem
    from ladpipe.learn.gp import GaussianProcess
    from ladpipe.learn.reducers import SubSample

    problem = example_problem(300, seed=4)
    pipe = Pipeline(
        [
            ("reduce", SubSample(n_bins=16, n_scan=360)),
            ("scale", StandardScaler()),
            ("model", GaussianProcess(kernel="matern32", n_restarts=0, max_iter=10, random_state=0)),
        ]
    ).fit(problem["X"][:250], problem["y"][:250, 0])
    return pipe, problem


def _export(gp_pipeline: tuple[Any, dict[str, Any]], out: Path, share: float | None) -> Path:
    from ladpipe.artifacts.example import example_meta
    from ladpipe.artifacts.export import export_policy

    pipe, problem = gp_pipeline
    meta = example_meta("SubSamp16", "GP-Matern32", 250, max_std_share=share)
    return export_policy(pipe, out, meta=meta, probe=problem["X"][250:270])


def _obs(problem: dict[str, Any], i: int, **changes: Any) -> Observation:
    obs = Observation(
        scans=[Scan(r[i], stamp_ns=T) for r in problem["ranges"]],
        gaze=Gaze(float(problem["gaze"][i]), True, 0.9, T),
        user=Command(float(problem["user_lin"][i]), float(problem["user_ang"][i]), T),
        t_ns=T,
    )
    return dataclasses.replace(obs, **changes)


def test_the_policy_falls_back_far_from_the_data_and_assists_near_it(
    gp_pipeline: tuple[Any, dict[str, Any]], tmp_path: Path
) -> None:
    _, problem = gp_pipeline
    policy = AssistPolicy.load(_export(gp_pipeline, tmp_path / "p", 0.5), allow_unsigned=True)
    assert policy.manifest["uncertainty"] == {"max_std_share": 0.5}
    near = [policy.predict(_obs(problem, i)) for i in range(250, 300)]  # held-out rows of the same problem
    assert all(p.fallback is None and p.std for p in near)
    far_cmd = Command(0.3, 25.0, T)  # a turn rate no demonstrator ever gave: far outside the data
    far = policy.predict(_obs(problem, 260, user=far_cmd))
    assert far.fallback is not None and far.fallback.startswith("model uncertain: assist_ang std ")
    assert "0.5 of its prior std" in far.fallback
    assert (far.linear, far.angular) == (0.3, 25.0) and far.targets == {}  # the driver's command, passed through
    assert far.std is not None and far.std["assist_ang"] > 0.5 * float(policy.program.prior_std()[0])
    nolimit = AssistPolicy.load(_export(gp_pipeline, tmp_path / "q", None), allow_unsigned=True)
    assert nolimit.predict(_obs(problem, 260, user=far_cmd)).fallback is None  # null: never falls back
    mean_only = AssistPolicy.load(tmp_path / "p", allow_unsigned=True, with_std=False)
    assert mean_only.predict(_obs(problem, 260, user=far_cmd)).fallback is None  # no std, no std fallback


def _rewrite_head(root: Path, edit: Any) -> None:
    """Edit the GP head's arrays and spec, then make the hashes match again (a consistent but wrong artifact)."""
    manifest = json.loads((root / "manifest.json").read_text())
    spec = next(h for h in manifest["pipeline"]["heads"] if h["op"] == "gp")
    arrays = dict(load_arrays((root / spec["file"]).read_bytes(), root / spec["file"]))
    edit(spec, arrays)
    write_npz(root / spec["file"], arrays)
    for f in manifest["files"]:
        if f["path"] == spec["file"]:
            data = (root / spec["file"]).read_bytes()
            f.update(sha256=hashlib.sha256(data).hexdigest(), size=len(data))
    manifest["content_hash"] = content_hash(manifest)
    (root / "manifest.json").write_text(json.dumps(manifest, indent=2))


def test_tampered_eigen_arrays_are_refused(gp_pipeline: tuple[Any, dict[str, Any]], tmp_path: Path) -> None:
    good = _export(gp_pipeline, tmp_path / "good", 0.5)

    def copy(name: str) -> Path:
        return Path(shutil.copytree(good, tmp_path / name))

    flipped = copy("flipped")  # a changed byte without a new hash: the file's sha256 no longer matches
    npz = flipped / "head0-gp.npz"
    arrays = dict(load_arrays(npz.read_bytes(), npz))
    arrays["eig_values"] = arrays["eig_values"] * 1.01
    write_npz(npz, arrays)
    with pytest.raises(VerificationError, match=r"file .head0-gp\.npz. has sha256"):
        AssistPolicy.load(flipped, allow_unsigned=True)

    cases: list[tuple[str, Any, str]] = [
        ("order", lambda s, a: a.update(eig_values=a["eig_values"][::-1].copy()), "not descending"),
        ("floor", lambda s, a: s.update(eig_floor=float(a["eig_values"][-1]) * 2), "down to at least eig_floor"),
        ("shape", lambda s, a: a.update(eig_vectors=a["eig_vectors"][:, :-1].copy()), "do not match"),
        ("missing", lambda s, a: a.pop("eig_values"), "'eig_values' missing"),
        ("nan", lambda s, a: a["eig_vectors"].__setitem__((0, 0), np.nan), "not finite"),
    ]
    for name, edit, message in cases:
        bad = copy(name)
        _rewrite_head(bad, edit)
        with pytest.raises(VerificationError, match=message):
            AssistPolicy.load(bad, allow_unsigned=True)


def test_an_artifact_from_before_the_eigen_arrays_loads_with_the_exact_std_and_no_fallback(
    gp_pipeline: tuple[Any, dict[str, Any]], tmp_path: Path
) -> None:
    _, problem = gp_pipeline
    new = AssistPolicy.load(_export(gp_pipeline, tmp_path / "new", 0.5), allow_unsigned=True)
    old_dir = Path(shutil.copytree(tmp_path / "new", tmp_path / "old"))

    def strip(spec: dict[str, Any], arrays: dict[str, Any]) -> None:
        spec.pop("eig_floor")
        arrays.pop("eig_vectors")
        arrays.pop("eig_values")

    _rewrite_head(old_dir, strip)
    manifest = json.loads((old_dir / "manifest.json").read_text())
    del manifest["uncertainty"]
    manifest["content_hash"] = content_hash(manifest)
    (old_dir / "manifest.json").write_text(json.dumps(manifest, indent=2))
    old = AssistPolicy.load(old_dir, allow_unsigned=True)
    gp = old.program.heads[0]
    assert isinstance(gp, ops.GaussianProcess) and gp.eig_vectors is None and old.max_std_share is None
    X = problem["X"][250:300]
    _, std_old = old.predict_features(X)
    exact = new.program.heads[0]
    assert isinstance(exact, ops.GaussianProcess)
    _, std_exact = new.program.run(X, with_std=True, max_std_share=None)
    np.testing.assert_array_equal(std_old, std_exact)
    far = _obs(problem, 260, user=Command(0.3, 25.0, T))
    assert old.predict(far).fallback is None and new.predict(far).fallback is not None


@pytest.mark.parametrize("share", [0, -0.1, 1.5, "half", True])
def test_a_bad_max_std_share_is_refused(share: Any) -> None:
    from ladpipe.params import PolicyParams

    with pytest.raises(UsageError, match=r"policy\.max_std_share"):
        PolicyParams({"max_std_share": share})
    if not isinstance(share, str | bool):
        problems = schema_problems({"max_std_share": share}, manifest_schema()["properties"]["uncertainty"])
        assert problems and "max_std_share" in problems[0]


def test_max_std_share_defaults_and_null() -> None:
    from ladpipe.params import DEFAULT_MAX_STD_SHARE, PolicyParams

    assert PolicyParams({}).max_std_share == DEFAULT_MAX_STD_SHARE
    assert PolicyParams({"max_std_share": None}).max_std_share is None
    assert PolicyParams({"max_std_share": 1}).max_std_share == 1.0


@pytest.mark.parametrize("white", [True, False], ids=["with-white-noise", "noise-free"])
def test_scikit_learn_gp_bounds_decide_as_the_exact_std(white: bool) -> None:
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

    from ladpipe.artifacts.convert import convert_model

    rng = np.random.default_rng(2)
    X = rng.uniform(-1.0, 1.0, size=(200, 2))
    y = np.sin(3 * X[:, 0]) + rng.normal(0.0, 0.1, 200)
    kernel = ConstantKernel(1.0) * Matern(length_scale=0.5, nu=1.5) + (WhiteKernel(0.01) if white else 0.0)
    est = GaussianProcessRegressor(kernel if white else ConstantKernel(1.0) * Matern(0.5, nu=1.5), alpha=1e-10,
                                   optimizer=None).fit(X, y)
    ((spec, arrays),) = convert_model(est, 2)
    head = ops.GaussianProcess(spec, arrays)
    Q = np.vstack([X[:20] + 0.05, X[:20] + 3.0])
    _, want = est.predict(Q, return_std=True)
    _, exact = head(Q, True, None)
    assert exact is not None
    np.testing.assert_allclose(exact[:, 0], want, rtol=1e-6, atol=1e-9)
    assert 0 < spec["eig_floor"] <= (0.01 if white else 0.0) + 1e-10  # the diagonal: white noise + alpha
    for share in (0.05, 0.2, 0.5, 0.9):
        _, std = head(Q, True, share)
        assert std is not None
        limit = share * head.prior_std()[0]
        np.testing.assert_array_equal(std[:, 0] > limit, exact[:, 0] > limit)
        assert np.all(std >= exact * (1 - 1e-9))
