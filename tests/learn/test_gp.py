"""The GP engine: learns known functions, honours weights, is deterministic, and keeps the sklearn contract."""

from __future__ import annotations

import functools
import subprocess
import sys
from typing import Any

import numpy as np
import pytest
from scipy import linalg
from sklearn.utils.estimator_checks import parametrize_with_checks

from ladpipe.arrays import F64
from ladpipe.learn.gp import (
    SKLEARN_EXPECTED_FAILURES,
    GaussianProcess,
    _kernel_scaled,
    kernel_matrix,
    log_marginal_likelihood,
)


def _smooth(n: int, d: int = 3, noise: float = 0.05, seed: int = 0) -> tuple[F64, F64]:
    rng = np.random.default_rng(seed)
    X = rng.uniform(-2.0, 2.0, size=(n, d))
    y = np.sin(1.5 * X[:, 0]) + (0.5 * X[:, 1] if d > 1 else 0.0) + noise * rng.normal(size=n)
    return X, y


@pytest.mark.parametrize("kernel", ["rbf", "matern32"])
@pytest.mark.parametrize("ard", [False, True])
def test_learns_a_known_function(kernel: str, ard: bool) -> None:
    X, y = _smooth(150)
    Xt, _ = _smooth(200, seed=1)
    truth = np.sin(1.5 * Xt[:, 0]) + 0.5 * Xt[:, 1]
    gp = GaussianProcess(kernel=kernel, ard=ard, n_restarts=1).fit(X, y)
    rmse = float(np.sqrt(np.mean((gp.predict(Xt) - truth) ** 2)))
    assert rmse < 0.1, rmse  # the target's range is about 4
    assert 0.3 * 0.05**2 < gp.noise_var_ * gp.y_scale_**2 < 3.0 * 0.05**2  # finds the noise level


def test_lml_matches_the_direct_formula_and_beats_the_start() -> None:
    X, y = _smooth(80)
    w = np.random.default_rng(3).uniform(0.5, 2.0, size=80)
    gp = GaussianProcess(kernel="matern32", n_restarts=0).fit(X, y, sample_weight=w)
    ys = (y - gp.y_mean_) / gp.y_scale_
    direct = log_marginal_likelihood(X, ys, gp.lengthscale_, gp.signal_var_, gp.noise_var_, kernel="matern32",
                                     sample_weight=w, jitter=gp.jitter_)
    assert gp.log_marginal_likelihood_value_ == pytest.approx(direct, rel=1e-9, abs=1e-8)
    start = log_marginal_likelihood(X, ys, np.sqrt(2 * X.var(0).sum()), 1.0, 0.1, kernel="matern32",
                                    sample_weight=w)
    assert gp.log_marginal_likelihood_value_ > start + 1.0
    # the optimum: nudging any hyper-parameter lowers the likelihood
    for dl, ds, dn in [(1.05, 1, 1), (0.95, 1, 1), (1, 1.1, 1), (1, 0.9, 1), (1, 1, 1.1), (1, 1, 0.9)]:
        nudged = log_marginal_likelihood(X, ys, gp.lengthscale_ * dl, gp.signal_var_ * ds, gp.noise_var_ * dn,
                                         kernel="matern32", sample_weight=w)
        assert nudged < gp.log_marginal_likelihood_value_ + 1e-6


def test_weights_are_noise_precisions() -> None:
    X, y = _smooth(60)
    w = np.random.default_rng(1).integers(0, 4, size=60).astype(float)
    one = GaussianProcess(n_restarts=1).fit(X, y, sample_weight=w)
    four = GaussianProcess(n_restarts=1).fit(X, y, sample_weight=4.0 * w)  # same Ky at 4 x the noise
    assert one.X_train_.shape[0] == int((w > 0).sum())  # weight 0 drops the sample
    keep = w > 0
    ys = (y[keep] - one.y_mean_) / one.y_scale_
    args = (X[keep], ys, one.lengthscale_, one.signal_var_)
    assert log_marginal_likelihood(*args, 4.0 * one.noise_var_, sample_weight=4.0 * w[keep]) == pytest.approx(
        log_marginal_likelihood(*args, one.noise_var_, sample_weight=w[keep]), rel=1e-12)
    # the optimiser stops within 0.003 nats, so the two fits agree to that tolerance, not to the last digit
    assert four.noise_var_ == pytest.approx(4.0 * one.noise_var_, rel=3e-2)
    np.testing.assert_allclose(four.predict(X), one.predict(X), atol=5e-3)  # noise sd is 0.05
    np.testing.assert_allclose(one.train_noise_, one.noise_var_ / w[w > 0] + one.jitter_)


def test_downweighted_outliers_are_ignored() -> None:
    X, y = _smooth(120, d=1, noise=0.02)
    bad = np.arange(0, 120, 10)
    y_bad = y.copy()
    y_bad[bad] += 3.0
    w = np.ones(120)
    w[bad] = 1e-4
    truth = np.sin(1.5 * X[:, 0])
    plain = GaussianProcess(n_restarts=0).fit(X, y_bad)
    weighted = GaussianProcess(n_restarts=0).fit(X, y_bad, sample_weight=w)
    err_plain = np.abs(plain.predict(X[bad]) - truth[bad]).mean()
    err_weighted = np.abs(weighted.predict(X[bad]) - truth[bad]).mean()
    assert err_weighted < 0.1 < err_plain


def test_restarts_are_deterministic_for_a_seed() -> None:
    X, y = _smooth(60)
    a = GaussianProcess(n_restarts=3, random_state=7).fit(X, y)
    b = GaussianProcess(n_restarts=3, random_state=7).fit(X, y)
    np.testing.assert_array_equal(a.alpha_, b.alpha_)
    np.testing.assert_array_equal(a.lengthscale_, b.lengthscale_)
    assert a.fit_report_[0]["run_losses"] == b.fit_report_[0]["run_losses"]
    assert len(a.fit_report_[0]["run_losses"]) == 4


def test_pilot_stages_reach_the_full_optimum() -> None:
    X, y = _smooth(400)
    staged = GaussianProcess(pilot_size=60, n_restarts=2).fit(X, y)
    assert [r["n"] for r in staged.fit_report_] == [100, 200, 400]  # halving down to pilot_size
    direct = GaussianProcess(pilot_size=0, n_restarts=0).fit(X, y)
    assert staged.log_marginal_likelihood_value_ >= direct.log_marginal_likelihood_value_ - 1e-3


def test_ard_finds_irrelevant_dimensions() -> None:
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, size=(150, 4))
    y = np.sin(1.5 * X[:, 0]) + np.cos(X[:, 1]) + 0.05 * rng.normal(size=150)
    gp = GaussianProcess(kernel="matern32", ard=True, n_restarts=1).fit(X, y)
    relevant, irrelevant = gp.lengthscale_[:2], gp.lengthscale_[2:]
    assert irrelevant.min() > 5.0 * relevant.max(), gp.lengthscale_


def test_std_small_near_data_large_far_away() -> None:
    X, y = _smooth(100, d=2)
    gp = GaussianProcess().fit(X, y)
    _, near = gp.predict(X[:10], return_std=True)
    _, far = gp.predict(X[:10] + 50.0, return_std=True)
    prior_sd = np.sqrt(gp.signal_var_) * gp.y_scale_
    assert near.max() < 0.2 * prior_sd
    np.testing.assert_allclose(far, prior_sd, rtol=1e-6)


def test_prediction_follows_the_documented_numpy_formula() -> None:
    X, y = _smooth(70)
    gp = GaussianProcess(kernel="matern32", ard=True).fit(X, y)
    x = X[:5] + 0.1
    Ks = kernel_matrix(x, gp.X_train_, gp.lengthscale_, gp.signal_var_, "matern32")
    mean = Ks @ gp.alpha_ * gp.y_scale_ + gp.y_mean_
    V = linalg.solve_triangular(gp.L_, Ks.T, lower=True)
    std = np.sqrt(np.maximum(gp.signal_var_ - (V**2).sum(0), 0.0)) * gp.y_scale_
    got_mean, got_std = gp.predict(x, return_std=True)
    np.testing.assert_allclose(got_mean, mean, rtol=1e-12)
    np.testing.assert_allclose(got_std, std, rtol=1e-7)  # s2 - |v|^2 cancels some digits
    Ky = kernel_matrix(gp.X_train_, gp.X_train_, gp.lengthscale_, gp.signal_var_, "matern32")
    np.testing.assert_allclose(gp.L_ @ gp.L_.T, Ky + np.diag(gp.train_noise_), atol=1e-10)
    for name in ("X_train_", "alpha_", "L_", "lengthscale_"):
        assert getattr(gp, name).dtype == np.float64


def test_multi_output_shares_hyperparameters() -> None:
    X, y = _smooth(100)
    Y = np.column_stack([y, -2.0 * y + 1.0])
    gp = GaussianProcess().fit(X, Y)
    assert gp.alpha_.shape == (100, 2)
    mean, std = gp.predict(X[:7], return_std=True)
    assert mean.shape == std.shape == (7, 2)
    np.testing.assert_allclose(mean[:, 1], -2.0 * mean[:, 0] + 1.0, rtol=1e-6, atol=1e-8)
    single = GaussianProcess().fit(X, y)
    np.testing.assert_allclose(mean[:, 0], single.predict(X[:7]), rtol=1e-4, atol=1e-4)


def test_time_budget_keeps_the_best_point_so_far() -> None:
    X, y = _smooth(300)
    GaussianProcess(n_restarts=0).fit(X[:20], y[:20])  # warm-up: torch's first calls are not what is tested
    # the budget is a fifth of what the unbounded fit takes on this machine, so it runs out however fast the host
    unbounded = GaussianProcess(n_restarts=50, pilot_size=100).fit(X, y)
    assert not unbounded.fit_report_[0]["out_of_time"]
    gp = GaussianProcess(n_restarts=50, time_budget_s=unbounded.fit_time_s_ / 5, pilot_size=100).fit(X, y)
    assert gp.fit_report_[0]["out_of_time"]
    assert gp.fit_report_[0]["runs"] < 51
    assert gp.fit_time_s_ < 5.0
    assert gp.alpha_.shape == (300,)  # the full-size posterior exists even when the budget ended early
    assert np.sqrt(np.mean((gp.predict(X) - y) ** 2)) < 0.2


def test_bad_parameters_are_refused() -> None:
    X, y = _smooth(20)
    with pytest.raises(ValueError, match="kernel"):
        GaussianProcess(kernel="cubic").fit(X, y)
    with pytest.raises(ValueError, match=r"(?i)sample.weight"):
        GaussianProcess().fit(X, y, sample_weight=np.zeros(20))


def test_importing_the_module_does_not_import_torch() -> None:
    code = "import sys, ladpipe.learn.gp; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@parametrize_with_checks([GaussianProcess(n_restarts=1, max_iter=50),  # type: ignore[untyped-decorator]
                          GaussianProcess(kernel="matern32", ard=True, n_restarts=0, max_iter=50)],
                         expected_failed_checks=lambda est: SKLEARN_EXPECTED_FAILURES)  # reasons in gp.py
def test_sklearn_contract(estimator: GaussianProcess, check: object) -> None:
    check(estimator)  # type: ignore[operator]


def _scan_like(n: int, seed: int = 0) -> tuple[F64, F64]:
    """Sweep-like inputs after the scaler: 60 sparse inverted-scan columns (constant ones included), 3 smooth ones."""
    rng = np.random.default_rng(seed)
    raw = np.where(rng.uniform(size=(n, 60)) < 0.6, 0.0, 1.0 / rng.uniform(0.02, 5.6, size=(n, 60)))
    raw[:, :4] = 0.0  # beams that never return: the scaler leaves them at 0
    raw[:, 4] = 0.0
    raw[0, 4] = 50.0  # one rare return: a near-constant column with one huge standardised value
    X = np.column_stack([raw, rng.uniform(-2.0, 2.0, size=(n, 3))])
    X = (X - X.mean(0)) / np.where(X.std(0) > 0, X.std(0), 1.0)
    y = np.sin(1.5 * X[:, -3]) + 0.5 * X[:, -2] + 0.05 * rng.normal(size=n)
    return X, y


def test_ard_objective_stays_finite_at_runaway_log_parameters() -> None:
    """Regression (sweep, SubSamp64 x GP-Matern32-ARD): L-BFGS stepped log lengthscales to -153/+451, then
    +-1e4; exp overflowed, the loss turned NaN and the line search ran until an OverflowError."""
    import torch

    from ladpipe.learn import _gp_torch

    def tensor(x: F64) -> torch.Tensor:
        return torch.tensor(x, dtype=torch.float64, requires_grad=True)

    X, y = _scan_like(120)
    n, d = X.shape
    w = np.ones(n)
    lower, upper = GaussianProcess(kernel="matern32", ard=True)._bounds(X, w)
    objective = _gp_torch._Objective(X, (y - y.mean())[:, None] / y.std(), w, kernel="matern32", ard=True,
                                     jitter=1e-8, deadline=None, bounds=(lower, upper))
    inside = np.clip(np.zeros(d + 1), lower, upper)
    t_in = tensor(inside)
    loss_in = objective(t_in)
    for ls in ([-153.0, 451.0], [-1e4, 2.8e4], [800.0, 800.0]):
        theta = np.concatenate([np.resize(ls, d), [-1.92]])
        t = tensor(theta)
        loss = objective(t)
        assert t.grad is not None
        grad = t.grad.numpy()
        assert np.isfinite(loss) and np.isfinite(grad).all(), (ls, loss)
        assert loss > min(loss_in, objective.best_loss)  # outside the box costs more than the best inside
        out = (theta < lower) | (theta > upper)
        assert np.all(np.sign(grad[out]) == np.sign(theta - np.clip(theta, lower, upper))[out])  # points back
    assert objective.best_theta is not None
    best = objective.best_theta
    assert np.all((best >= lower) & (best <= upper))


def test_ard_fit_on_scan_like_columns_is_finite_bounded_and_deterministic() -> None:
    X, y = _scan_like(200)
    fits = [GaussianProcess(kernel="matern32", ard=True, n_restarts=1, pilot_size=50, random_state=3).fit(X, y)
            for _ in range(2)]
    gp = fits[0]
    lower, upper = gp._bounds(X, np.ones(len(X)))
    log_ls = np.log(gp.lengthscale_)
    assert np.isfinite(log_ls).all() and np.all((log_ls >= lower[:-1] - 1e-12) & (log_ls <= upper[:-1] + 1e-12))
    assert np.isfinite(gp.log_marginal_likelihood_value_)
    np.testing.assert_array_equal(fits[1].lengthscale_, gp.lengthscale_)
    Xt, yt = _scan_like(200, seed=1)
    rmse = float(np.sqrt(np.mean((gp.predict(Xt) - yt) ** 2)))
    assert rmse < 0.3, rmse  # learns the smooth part (range about 4) despite 60 sparse columns
    ys = (y - gp.y_mean_) / gp.y_scale_
    direct = log_marginal_likelihood(X, ys, gp.lengthscale_, gp.signal_var_, gp.noise_var_, kernel="matern32",
                                     jitter=gp.jitter_)
    assert gp.log_marginal_likelihood_value_ == pytest.approx(direct, rel=1e-9, abs=1e-8)


def test_eval_budget_bounds_the_work_deterministically() -> None:
    X, y = _scan_like(400)
    kw = {"kernel": "matern32", "ard": True, "n_restarts": 2, "pilot_size": 50, "random_state": 1}
    free = GaussianProcess(**kw, max_evals_full=None).fit(X, y)  # type: ignore[arg-type]
    budget = 0.25  # in evaluations on 1,000 samples (the unit for fits smaller than that)
    capped = [GaussianProcess(**kw, max_evals_full=budget).fit(X, y) for _ in range(2)]  # type: ignore[arg-type]
    free_work = sum(r["cost"] for r in free.fit_report_)
    work = sum(r["cost"] for r in capped[0].fit_report_)
    assert free_work > 2.0 * budget  # the cap binds: unbounded, this fit does more than twice the work
    assert work <= budget + 1e-9, capped[0].fit_report_
    assert capped[0].fit_report_[-1]["n"] == 400  # the final stage always runs (its reserve)
    np.testing.assert_array_equal(capped[1].lengthscale_, capped[0].lengthscale_)  # same seed, same fit
    np.testing.assert_array_equal(capped[1].alpha_, capped[0].alpha_)
    assert capped[1].noise_var_ == capped[0].noise_var_
    assert capped[0].log_marginal_likelihood_value_ <= free.log_marginal_likelihood_value_ + 1e-6


def test_signal_variance_is_profiled_to_its_optimum() -> None:
    X, y = _smooth(90)
    gp = GaussianProcess(kernel="rbf", n_restarts=0).fit(X, y)
    ys = (y - gp.y_mean_) / gp.y_scale_
    Ky = kernel_matrix(X, X, gp.lengthscale_, gp.signal_var_, "rbf") + np.diag(gp.train_noise_)
    alpha = linalg.solve(Ky, ys)
    # at fixed lengthscale and noise ratio, the optimal signal variance gives y^T Ky^-1 y = n
    assert float(ys @ alpha) == pytest.approx(len(ys), rel=1e-8)


@pytest.mark.parametrize("kernel", ["rbf", "matern32"])
@pytest.mark.parametrize("ard", [False, True])
def test_objective_gradient_matches_finite_differences(kernel: str, ard: bool) -> None:
    """The closed-form gradient (scalars folded into the traces, isotropic distances rescaled) is the loss's."""
    from ladpipe.learn import _gp_torch

    X, y = _smooth(60, d=3, noise=0.1, seed=3)
    Y = ((y - y.mean()) / y.std())[:, None]
    w = np.linspace(0.5, 2.0, len(y))
    objective = _gp_torch._Objective(X, Y, w, kernel=kernel, ard=ard, jitter=1e-8, deadline=None)
    theta = np.array([0.3, -0.2, 0.1, -2.5]) if ard else np.array([0.2, -2.5])
    _, grad = objective.evaluate(theta)
    assert grad is not None
    h = 1e-5
    for i in range(theta.size):
        step = np.zeros_like(theta)
        step[i] = h
        numeric = (objective.evaluate(theta + step, grad=False)[0]
                   - objective.evaluate(theta - step, grad=False)[0]) / (2 * h)
        assert grad[i] == pytest.approx(numeric, rel=1e-4, abs=1e-7), (i, grad, numeric)


@pytest.mark.parametrize("kernel", ["rbf", "matern32"])
def test_fitted_factor_is_the_cholesky_at_the_fitted_point(kernel: str) -> None:
    """The factor handed back without a copy (its last, gradient-free evaluation) is that of the fitted Ky."""
    X, y = _smooth(300, d=2, noise=0.1, seed=4)
    gp = GaussianProcess(kernel=kernel, pilot_size=50).fit(X, y)
    Ky = kernel_matrix(X, X, gp.lengthscale_, gp.signal_var_, kernel) + np.diag(gp.train_noise_)
    np.testing.assert_allclose(gp.L_, linalg.cholesky(Ky, lower=True), rtol=1e-7, atol=1e-9)
    ys = (y - gp.y_mean_) / gp.y_scale_
    np.testing.assert_allclose(gp.alpha_, linalg.cho_solve((gp.L_, True), ys), rtol=1e-7, atol=1e-9)


def test_small_pages_restores_numpy_setting() -> None:
    from ladpipe.learn import _gp_torch

    setter = np._core.multiarray._set_madvise_hugepage  # type: ignore[attr-defined]
    original = bool(setter(True))
    try:
        for before in (True, False):
            setter(before)
            with _gp_torch.small_pages():
                assert setter(False) is False  # off inside
            assert bool(setter(before)) is before
    finally:
        setter(original)


@pytest.mark.parametrize("kernel", ["rbf", "matern32"])
@pytest.mark.parametrize("ard", [False, True])
def test_float32_inverse_gradient_matches_float64(kernel: str, ard: bool, monkeypatch: pytest.MonkeyPatch
                                                  ) -> None:
    """The polish's float32 A^-1 changes the gradient by rounding only; the loss not at all; and past the
    condition bound it is float64 (bit for bit)."""
    from ladpipe.learn import _gp_torch

    X, y = _smooth(200, d=3, noise=0.1, seed=5)
    Y = ((y - y.mean()) / y.std())[:, None]
    w = np.linspace(0.5, 2.0, len(y))
    theta = np.array([0.3, -0.2, 0.1, -4.0]) if ard else np.array([0.2, -4.0])
    results = {}
    for mode in (False, True):
        objective = _gp_torch._Objective(X, Y, w, kernel=kernel, ard=ard, jitter=1e-8, deadline=None)
        objective.inverse32 = mode
        results[mode] = objective.evaluate(theta)
        assert (objective._c32 is not None) is mode  # the float32 path really ran
    (loss64, g64), (loss32, g32) = results[False], results[True]
    assert g64 is not None and g32 is not None
    assert loss32 == loss64
    assert not np.array_equal(g32, g64)  # rounded: it did differ ...
    np.testing.assert_allclose(g32, g64, rtol=1e-4, atol=1e-6)  # ... by float32 rounding only
    monkeypatch.setattr(_gp_torch, "_F32_COND", 1.0)  # every A is past the bound now
    objective = _gp_torch._Objective(X, Y, w, kernel=kernel, ard=ard, jitter=1e-8, deadline=None)
    objective.inverse32 = True
    _, g_fallback = objective.evaluate(theta)
    assert objective._c32 is None
    assert g_fallback is not None and np.array_equal(g_fallback, g64)


def test_stalled_subset_run_ends_and_keeps_its_best_point() -> None:
    """A run whose last ``stall`` evaluations gained under ``stall_tol`` ends (not as a spent budget)."""
    from ladpipe.learn import _gp_torch

    X, y = _smooth(120, d=2, noise=0.1, seed=6)
    Y = ((y - y.mean()) / y.std())[:, None]
    w = np.ones(len(y))

    def run(stall: int | None, tol: float) -> tuple[int, bool, _gp_torch._Objective]:
        objective = _gp_torch._Objective(X, Y, w, kernel="matern32", ard=False, jitter=1e-8, deadline=None)
        objective.stall, objective.stall_tol = stall, tol
        objective.start_run()
        _, stopped, _ = _gp_torch._run(objective, np.array([1.5, 0.0]), max_iter=100, tolerance_grad=1e-12,
                                       tolerance_change=1e-15, memory=None)
        return objective.evals, stopped, objective

    full_evals, full_stopped, _ = run(None, 0.0)
    evals, stopped, short = run(3, 1e9)  # any 3 evaluations "gain too little": the first 4 run, then it ends
    assert not stopped and not full_stopped
    assert evals == 4 < full_evals
    assert short.run_best_theta is not None and short.run_best == short.best_loss
    evals_off, _, _ = run(3, -1.0)  # a negative tolerance never stalls
    assert evals_off == full_evals


@pytest.mark.parametrize("ard", [False, True])
def test_factor_of_a_best_point_with_a_gradient_is_recomputed_exactly(ard: bool) -> None:
    """A best point evaluated with a gradient (potri overwrote its factor) gets its factor back bit for bit."""
    from ladpipe.learn import _gp_torch

    X, y = _smooth(150, d=3, noise=0.1, seed=7)
    Y = ((y - y.mean()) / y.std())[:, None]
    w = np.linspace(0.5, 2.0, len(y))
    best = np.array([0.3, -0.2, 0.1, -3.0]) if ard else np.array([0.2, -3.0])
    worse = best + 1.5

    def factor(*points: tuple[F64, bool]) -> _gp_torch.Factor:
        objective = _gp_torch._Objective(X, Y, w, kernel="matern32", ard=ard, jitter=1e-8, deadline=None)
        objective.keep_factor = True
        for theta, grad in points:
            objective.evaluate(theta, grad=grad)
        out = objective.factor()
        assert out is not None
        return out

    kept = factor((best, False))  # gradient-free: the factor stays in C (the reference)
    for points in (((best, True),), ((best, True), (worse, True)), ((best, True), (worse, False))):
        again = factor(*points)
        assert np.array_equal(again.L, kept.L) and np.array_equal(again.alpha, kept.alpha)
        assert again.jitter == kept.jitter and again.lml == kept.lml


def _sklearn_gp(gp: GaussianProcess, kernel: str, ard: bool, *, normalize_y: bool) -> Any:
    """scikit-learn's GaussianProcessRegressor at ``gp``'s fitted hyper-parameters, fixed: the same kernel
    (signal variance x RBF or Matern nu=3/2), each sample's noise as its per-sample ``alpha``."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Matern

    ls = gp.lengthscale_ if ard else float(gp.lengthscale_[0])
    shape = RBF(ls, "fixed") if kernel == "rbf" else Matern(ls, "fixed", nu=1.5)
    return GaussianProcessRegressor(ConstantKernel(gp.signal_var_, "fixed") * shape, alpha=gp.train_noise_,
                                    optimizer=None, normalize_y=normalize_y)


@pytest.mark.parametrize("kernel", ["rbf", "matern32"])
@pytest.mark.parametrize("ard", [False, True])
def test_agrees_with_scikit_learn_at_the_same_hyper_parameters(kernel: str, ard: bool) -> None:
    """Log marginal likelihood, posterior mean and latent std equal scikit-learn's at small n."""
    X, y = _smooth(40)
    Xt, _ = _smooth(25, seed=1)
    gp = GaussianProcess(kernel=kernel, ard=ard, n_restarts=0).fit(X, y)
    sk = _sklearn_gp(gp, kernel, ard, normalize_y=True).fit(X, y)  # same normalisation: mean, population std
    assert gp.log_marginal_likelihood_value_ == pytest.approx(sk.log_marginal_likelihood_value_, rel=1e-9, abs=1e-8)
    mean, std = gp.predict(Xt, return_std=True)
    sk_mean, sk_std = sk.predict(Xt, return_std=True)
    np.testing.assert_allclose(mean, sk_mean, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(std, sk_std, rtol=1e-7, atol=1e-10)
    # weighted: sample i's noise is noise / w_i (scikit-learn's alpha_i); the targets are normalised with weights
    w = np.random.default_rng(2).uniform(0.5, 2.0, size=40)
    gpw = GaussianProcess(kernel=kernel, ard=ard, n_restarts=0).fit(X, y, sample_weight=w)
    ys = (y - gpw.y_mean_) / gpw.y_scale_
    skw = _sklearn_gp(gpw, kernel, ard, normalize_y=False).fit(X, ys)
    assert gpw.log_marginal_likelihood_value_ == pytest.approx(skw.log_marginal_likelihood_value_, rel=1e-9,
                                                               abs=1e-8)
    assert log_marginal_likelihood(X, ys, gpw.lengthscale_, gpw.signal_var_, gpw.noise_var_, kernel=kernel,
                                   sample_weight=w, jitter=gpw.jitter_) == pytest.approx(
        skw.log_marginal_likelihood_value_, rel=1e-10, abs=1e-9)
    mean_w, std_w = gpw.predict(Xt, return_std=True)
    skw_mean, skw_std = skw.predict(Xt, return_std=True)
    np.testing.assert_allclose(mean_w, skw_mean * gpw.y_scale_ + gpw.y_mean_, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(std_w, skw_std * gpw.y_scale_, rtol=1e-7, atol=1e-10)


def test_finds_at_least_scikit_learns_optimum_at_small_n() -> None:
    """From the same data, scikit-learn's own optimiser (10 restarts) finds no higher likelihood than ours."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    X, y = _smooth(60)
    gp = GaussianProcess(kernel="rbf", n_restarts=3).fit(X, y)
    kernel = ConstantKernel(1.0, (1e-5, 1e3)) * RBF(1.0, (1e-3, 1e3)) + WhiteKernel(0.1, (1e-8, 1e1))
    sk = GaussianProcessRegressor(kernel, normalize_y=True, n_restarts_optimizer=10, random_state=0).fit(X, y)
    assert gp.log_marginal_likelihood_value_ >= sk.log_marginal_likelihood_value_ - 1e-3


def test_fit_fixed_reproduces_a_fit_and_conditions_on_more_rows() -> None:
    """At a fit's own hyper-parameters and rows, ``fit_fixed`` gives that fit's posterior; on more rows from the
    same function it predicts at least as well (what the sweep's row-cap check measures)."""
    rng = np.random.default_rng(3)
    X = rng.uniform(-2, 2, size=(400, 2))
    y = np.sin(2 * X[:, 0]) * np.cos(X[:, 1]) + 0.05 * rng.standard_normal(400)
    w = rng.choice([1.0, 2.0], 400)
    gp = GaussianProcess(kernel="matern32", max_iter=30, n_restarts=0).fit(X[:150], y[:150], w[:150])
    hyper = {"lengthscale": gp.lengthscale_, "signal_var": gp.signal_var_, "noise_var": gp.noise_var_,
             "y_mean": gp.y_mean_, "y_scale": gp.y_scale_}
    same = GaussianProcess(kernel="matern32").fit_fixed(X[:150], y[:150], w[:150], **hyper)
    Xt = rng.uniform(-2, 2, size=(200, 2))
    np.testing.assert_allclose(same.predict(Xt), gp.predict(Xt), rtol=1e-8, atol=1e-10)
    more = GaussianProcess(kernel="matern32").fit_fixed(X, y, w, **hyper)
    truth = np.sin(2 * Xt[:, 0]) * np.cos(Xt[:, 1])
    assert np.sqrt(np.mean((more.predict(Xt) - truth) ** 2)) < np.sqrt(np.mean((gp.predict(Xt) - truth) ** 2))


def _dtc_dense(gp: GaussianProcess, Z: F64, X: F64, y: F64, *, w: F64,
               Xt: F64) -> tuple[F64, F64]:
    """The projected-process (DTC) predictive by its textbook formula, dense inverses, normalised units."""
    ls, s2, kern = gp.lengthscale_, gp.signal_var_, gp.kernel
    Kzz = kernel_matrix(Z, Z, ls, s2, kern) + gp.jitter_ * np.eye(len(Z))  # the jitter the fit added
    Kzx = kernel_matrix(Z, X, ls, s2, kern)
    Kzt = kernel_matrix(Z, Xt, ls, s2, kern)
    lam_inv = w / gp.noise_var_
    S = Kzz + (Kzx * lam_inv) @ Kzx.T
    ys = (y - gp.y_mean_) / gp.y_scale_
    mean = Kzt.T @ np.linalg.solve(S, Kzx @ (lam_inv * ys)) * gp.y_scale_ + gp.y_mean_
    B = np.linalg.inv(Kzz) - np.linalg.inv(S)
    var = s2 - np.einsum("it,ij,jt->t", Kzt, B, Kzt)
    return mean, np.sqrt(np.maximum(var, 0.0)) * gp.y_scale_


def test_condition_through_inducing_points_is_the_projected_posterior() -> None:
    """``condition`` on more rows than the fit's: the DTC posterior through the fit's rows (mean and std against the
    textbook formula), ``X_train_`` the inducing points, and a better fit than the subset alone."""
    rng = np.random.default_rng(4)
    X = rng.uniform(-2, 2, size=(500, 2))
    truth = np.sin(2 * X[:, 0]) * np.cos(X[:, 1])
    y = truth + 0.1 * rng.standard_normal(500)
    w = rng.choice([1.0, 3.0], 500)
    sub = GaussianProcess(kernel="matern32", ard=True, max_iter=30, n_restarts=0).fit(X[:120], y[:120], w[:120])
    gp = GaussianProcess(kernel="matern32", ard=True, max_iter=30, n_restarts=0).fit(X[:120], y[:120], w[:120])
    gp.condition(X, y, w)
    assert gp.sparse_ and gp.n_conditioned_ == 500 and gp.X_train_.shape == (120, 2)
    np.testing.assert_array_equal(gp.lengthscale_, sub.lengthscale_)  # the hyper-parameters are the subset's
    Xt = rng.uniform(-2, 2, size=(200, 2))
    mean, std = gp.predict(Xt, return_std=True)
    want_mean, want_std = _dtc_dense(gp, X[:120], X, y, w=w, Xt=Xt)
    np.testing.assert_allclose(mean, want_mean, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(std, want_std, rtol=1e-6, atol=1e-8)
    test_truth = np.sin(2 * Xt[:, 0]) * np.cos(Xt[:, 1])
    err = np.sqrt(np.mean((mean - test_truth) ** 2))
    assert err < 0.9 * np.sqrt(np.mean((sub.predict(Xt) - test_truth) ** 2))


@pytest.mark.parametrize("kernel", ["rbf", "matern32"])
def test_every_row_as_inducing_point_is_the_exact_gp(kernel: str) -> None:
    """With Z = X the projected posterior is the exact one: alpha, the std's factor, mean and std, to rounding.

    At hyper-parameters where Kzz is well conditioned: the whitened basis (Lz^-1) loses about cond(Kzz) digits.
    """
    from ladpipe.learn._gp_sparse import projected_posterior, std_factor

    X, y = _smooth(200)
    w = np.where(np.arange(200) % 3 == 0, 2.0, 1.0)
    gp = GaussianProcess(kernel=kernel).fit_fixed(X, y, w, lengthscale=[0.5, 0.75, 1.0], signal_var=1.3,
                                                  noise_var=1e-3, y_mean=0.2, y_scale=0.7)
    Zs = X / gp.lengthscale_
    ys = ((y - 0.2) / 0.7)[:, None]
    post = projected_posterior(Zs, Zs, ys, w, signal_var=1.3, noise_var=1e-3, jitter=0.0,
                               kernel=functools.partial(_kernel_scaled, signal_var=1.3, kernel=kernel))
    assert post.jitter == 0.0 and gp.jitter_ == 0.0
    np.testing.assert_allclose(post.alpha[:, 0], gp.alpha_, rtol=0, atol=1e-10 * np.abs(gp.alpha_).max())
    L = std_factor(post.Lz, post.Q)
    np.testing.assert_allclose(L, gp.L_, rtol=0, atol=1e-11)
    sparse = GaussianProcess(kernel=kernel).fit_fixed(X, y, w, lengthscale=[0.5, 0.75, 1.0], signal_var=1.3,
                                                      noise_var=1e-3, y_mean=0.2, y_scale=0.7)
    sparse.alpha_, sparse.L_ = post.alpha[:, 0], L
    Xt = np.random.default_rng(1).uniform(-2.5, 2.5, size=(100, 3))
    for got, want in zip(sparse.predict(Xt, return_std=True), gp.predict(Xt, return_std=True), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-11)


def test_condition_is_exact_up_to_max_exact_and_deterministic() -> None:
    """Up to ``max_exact`` rows ``condition`` is ``fit_fixed`` on them; the projected fit repeats to the bit, for a
    2-D target too."""
    X, y = _smooth(300)
    Y = np.column_stack([y, np.cos(X[:, 2])])

    def fitted() -> GaussianProcess:
        return GaussianProcess(kernel="rbf", max_iter=20, n_restarts=0).fit(X[:80], Y[:80])

    exact = fitted().condition(X, Y, max_exact=300)
    assert not exact.sparse_ and exact.n_conditioned_ == 300 and exact.X_train_.shape[0] == 300
    hyper = fitted()
    want = GaussianProcess(kernel="rbf").fit_fixed(
        X, Y, lengthscale=hyper.lengthscale_, signal_var=hyper.signal_var_, noise_var=hyper.noise_var_,
        y_mean=hyper.y_mean_, y_scale=hyper.y_scale_)
    Xt = X[:50] + 0.1
    np.testing.assert_array_equal(exact.predict(Xt), want.predict(Xt))
    a, b = fitted().condition(X, Y), fitted().condition(X, Y)
    assert a.sparse_ and a.alpha_.shape == (80, 2)
    for got, again in zip(a.predict(Xt, return_std=True), b.predict(Xt, return_std=True), strict=True):
        np.testing.assert_array_equal(got, again)
    with pytest.raises(ValueError, match="shape"):
        fitted().condition(X, y)


def test_condition_keeps_a_seeded_subset_as_inducing_points() -> None:
    """``n_inducing``: a seeded subset of the fit's rows becomes the inducing points (their noise with them), the
    posterior is the projected one through exactly those, and the choice repeats for a seed."""
    rng = np.random.default_rng(4)
    X = rng.uniform(-2, 2, size=(400, 2))
    y = np.sin(2 * X[:, 0]) * np.cos(X[:, 1]) + 0.1 * rng.standard_normal(400)
    w = np.where(np.arange(400) % 4 == 0, 2.0, 1.0)

    def fitted() -> GaussianProcess:
        return GaussianProcess(kernel="matern32", ard=True, max_iter=30, n_restarts=0, random_state=3).fit(
            X[:150], y[:150], w[:150])

    gp = fitted().condition(X, y, w, n_inducing=60)
    assert gp.sparse_ and gp.X_train_.shape == (60, 2) and gp.train_noise_.shape == (60,)
    rows = [int(np.flatnonzero((X[:150] == z).all(1))[0]) for z in gp.X_train_]
    np.testing.assert_allclose(gp.train_noise_, gp.noise_var_ / w[rows] + fitted().jitter_)
    Xt = X[:40] + 0.05
    mean, std = gp.predict(Xt, return_std=True)
    want_mean, want_std = _dtc_dense(gp, X[rows], X, y, w=w, Xt=Xt)
    np.testing.assert_allclose(mean, want_mean, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(std, want_std, rtol=1e-6, atol=1e-8)
    np.testing.assert_array_equal(fitted().condition(X, y, w, n_inducing=60).X_train_, gp.X_train_)
    with pytest.raises(ValueError, match="n_inducing"):
        fitted().condition(X, y, w, n_inducing=0)


def test_jittered_cholesky_escalates_in_place_and_names_the_matrix_when_it_gives_up() -> None:
    from ladpipe.learn._gp_sparse import jittered_cholesky

    v = np.arange(1.0, 5.0)
    singular = np.outer(v, v)  # rank 1: needs jitter
    A = singular.copy()
    L, added = jittered_cholesky(A, first=0.0, step=1e-8, what="the test matrix", fix="f")
    assert added > 0.0 and np.allclose(L @ L.T, singular + added * np.eye(4))
    assert np.array_equal(A, singular + added * np.eye(4))  # raised in place, by exactly the jitter returned
    with pytest.raises(ValueError, match="the test matrix is not positive definite even with jitter; fix it"):
        jittered_cholesky(-np.eye(3), first=0.0, step=1e-12, what="the test matrix", fix="fix it")
