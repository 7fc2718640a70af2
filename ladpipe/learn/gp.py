"""Gaussian-process regression with marginal-likelihood hyper-parameters, fast enough for the sweep.

The engine was chosen by measurement against scikit-learn's ``GaussianProcessRegressor`` and GPyTorch
(``benchmarks/bench_gp.py``; the figures are in ``benchmarks/results/gp_engine.md``): one evaluation is an
in-place LAPACK Cholesky plus inverse, with O(n^2) memory whatever the number of features (scikit-learn builds
an n x n x d gradient tensor, which ARD on a 363-feature scan cannot afford). The signal variance is profiled
out in closed form; restarts run on a small random subset and the best is refined on nested subsets that double
up to all samples, carrying the curvature, so the full-size stage needs few evaluations. ARD fits on many
features (67, 363) end near zero noise: the pilot cannot identify that many lengthscales.

The hyper-parameters may come from a capped subset while the posterior conditions on every row
(:meth:`GaussianProcess.condition`: exactly, or through that subset as inducing points, whose artifact costs the
wheelchair what the subset's did).

Only ``fit`` imports torch (lazily, through ``ladpipe.learn._gp_torch``); prediction is numpy.
"""

from __future__ import annotations

import functools
import math
import time
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import linalg
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.utils import check_random_state
from sklearn.utils.validation import _check_sample_weight, check_is_fitted, validate_data
from threadpoolctl import threadpool_limits

__all__ = ["KERNELS", "SKLEARN_EXPECTED_FAILURES", "GaussianProcess", "kernel_matrix", "log_marginal_likelihood"]

KERNELS = ("rbf", "matern32")
_LOG_2PI = math.log(2.0 * math.pi)

# For ``check_estimator(..., expected_failed_checks=...)`` / ``parametrize_with_checks``, with the reason.
SKLEARN_EXPECTED_FAILURES = {
    "check_sample_weight_equivalence_on_dense_data":
        "weights are noise precisions (noise / w), not frequency weights: repeated samples make K singular and "
        "the marginal likelihood unbounded as the noise goes to zero, so the fits cannot agree",
}
_NOISE_FLOOR = 1e-6  # smallest noise-to-signal variance ratio: keeps cond(Ky) below about n / 1e-6
_FINAL_RESERVE = 4.0  # of max_evals_full, kept for the full-size stage
_STAGE_GROWTH = 2  # each refinement stage has this many times the samples of the previous one


def kernel_matrix(A: npt.ArrayLike, B: npt.ArrayLike, lengthscale: npt.ArrayLike, signal_var: float,
                  kernel: str = "rbf") -> npt.NDArray[np.float64]:
    """k(A, B) for the squared-exponential (``"rbf"``) or Matern 3/2 (``"matern32"``) kernel; numpy only.

    ``lengthscale`` is a scalar or one value per feature (ARD). With Z = A / l, Z' = B / l and
    D = ||Z_i - Z'_j||^2: rbf = s2 exp(-D / 2), matern32 = s2 (1 + sqrt(3 D)) exp(-sqrt(3 D)).
    """
    ls = np.asarray(lengthscale, dtype=np.float64)
    Za = np.asarray(A, dtype=np.float64) / ls
    Zb = np.asarray(B, dtype=np.float64) / ls
    return _kernel_scaled(Za, Zb, (Zb * Zb).sum(1), signal_var, kernel)


def _kernel_scaled(Za: npt.NDArray[np.float64], Zb: npt.NDArray[np.float64], sq_b: npt.NDArray[np.float64],
                   signal_var: float, kernel: str) -> npt.NDArray[np.float64]:
    """k from inputs already divided by the lengthscales (``sq_b``: squared row norms of Zb, reusable)."""
    D = (Za * Za).sum(1)[:, None] + sq_b[None, :] - 2.0 * (Za @ Zb.T)
    np.maximum(D, 0.0, out=D)
    if kernel == "rbf":
        return np.asarray(signal_var * np.exp(-0.5 * D))
    if kernel == "matern32":
        r = np.sqrt(3.0 * D)
        return np.asarray(signal_var * (1.0 + r) * np.exp(-r))
    raise ValueError(f"unknown kernel {kernel!r}; use one of {', '.join(KERNELS)}")


def log_marginal_likelihood(X: npt.ArrayLike, y: npt.ArrayLike, lengthscale: npt.ArrayLike, signal_var: float,
                            noise_var: float, *, kernel: str = "rbf", sample_weight: npt.ArrayLike | None = None,
                            jitter: float = 0.0) -> float:
    """log p(y | X) of a zero-mean GP, the direct formula (numpy + scipy), summed over the columns of y.

    Sample i has noise variance ``noise_var / w_i``; ``jitter`` is added to the diagonal:
    ``-y^T Ky^-1 y / 2 - log|Ky| / 2 - n log(2 pi) / 2`` with ``Ky = K + diag(noise_var / w) + jitter I``.
    """
    Xa = np.asarray(X, dtype=np.float64)
    Y = np.asarray(y, dtype=np.float64).reshape(Xa.shape[0], -1)
    n, k = Y.shape
    w = np.ones(n) if sample_weight is None else np.asarray(sample_weight, dtype=np.float64)
    Ky = kernel_matrix(Xa, Xa, lengthscale, signal_var, kernel)
    Ky[np.diag_indices(n)] += noise_var / w + jitter
    L = linalg.cholesky(Ky, lower=True)
    alpha = linalg.cho_solve((L, True), Y)
    return -0.5 * float((Y * alpha).sum()) - k * float(np.log(np.diag(L)).sum()) - 0.5 * n * k * _LOG_2PI


class GaussianProcess(RegressorMixin, BaseEstimator):  # type: ignore[misc]
    """Exact GP regressor; hyper-parameters maximise the (sample-weighted) log marginal likelihood.

    Kernel ``"rbf"`` (squared exponential) or ``"matern32"``, isotropic or ``ard`` (one lengthscale per feature),
    plus a signal variance and a Gaussian noise variance. Sample weights are noise precisions: sample i gets noise
    ``noise_var_ / w_i`` (weight 0 drops it). They are not frequency weights: repeating a sample makes K singular
    and the likelihood unbounded as the noise goes to zero, so weights > 1 cannot mean "seen w times" here.

    Fitting: the signal variance is profiled out in closed form (for a noise-to-signal ratio r and lengthscales
    l, the best s2 is y^T (K0 + r/w)^-1 y / n), leaving log lengthscales and log r. Restarts (``n_restarts``
    random starts besides the data-based one, seeded by ``random_state``) run L-BFGS (torch, strong Wolfe)
    on a pilot subset, the smallest of nested random subsets n/2, n/4, ... (each >= ``pilot_size``); the best
    is refined by L-BFGS on each larger subset, carrying the curvature, and at full size by projected
    quasi-Newton steps from that curvature, the last one without a gradient (a Cholesky only) once the model
    predicts under 0.1 nats to go. With many features per pilot sample (ARD) the starts move to the pilot's
    isotropic optimum first. Jitter is escalated on Cholesky failure.

    Work: ``max_evals_full`` caps it deterministically, counted in full-size evaluations (one on m of the n
    samples counts m^2 (m + 4 d) / n^2 (n + 4 d), about (m / n)^3; n taken as at least 1,000, so that small
    fits are not cut short); up to 4 of them are kept for the full-size stage. Same data, parameters and
    seed: the same fit, whatever the machine's load. ``time_budget_s`` is a wall-clock cap on top (the best
    point so far is kept; the fit is then only deterministic if it is not reached).

    Fitted state (plain numpy float64; the runtime predicts from it without this class)::

        X_train_ (n, d)  alpha_ (n,) or (n, k)  L_ (n, n) lower  lengthscale_ (d,)  signal_var_  noise_var_
        y_mean_, y_scale_ (float, or (k,) for a 2-D y)  train_noise_ (n,)  jitter_
        log_marginal_likelihood_value_  n_features_in_  fit_time_s_  n_iter_  fit_report_
        n_conditioned_ (rows the posterior conditions on)  sparse_ (whether through inducing points)

    :meth:`condition` then conditions on more rows at these hyper-parameters: exactly, or (more rows than
    ``X_train_``) through ``X_train_`` as inducing points, the projected-process posterior of
    :mod:`ladpipe.learn._gp_sparse`. Its state has the same form: ``X_train_`` (m, d) the inducing points,
    ``alpha_`` (m,), and ``L_`` a lower-triangular factor of the A with ``var = prior - k^T A^-1 k``, so the
    formulas below (and the runtime's GP head) serve both; ``train_noise_`` is the inducing rows' noise and
    ``log_marginal_likelihood_value_`` that of the hyper-parameter fit's rows.

    Prediction for rows x (m, d), with ``kernel_matrix`` above (``kernel`` is this estimator's parameter)::

        Ks   = kernel_matrix(x, X_train_, lengthscale_, signal_var_, kernel)     # (m, n)
        mean = Ks @ alpha_ * y_scale_ + y_mean_
        V    = solve_triangular(L_, Ks.T, lower=True)                             # (n, m)
        std  = sqrt(max(signal_var_ - sum(V**2, axis=0), 0)) * y_scale_          # latent f, noise excluded

    For an exact posterior ``L_`` is the Cholesky factor of ``K(X_train_, X_train_) + diag(train_noise_)``, where
    ``train_noise_ = noise_var_ / w + jitter_``. ``signal_var_`` and ``noise_var_`` are in normalised target
    units (multiply by ``y_scale_**2``). ``log_marginal_likelihood_value_`` is :func:`log_marginal_likelihood`
    of the normalised targets ``(y - y_mean_) / y_scale_`` at the fitted hyper-parameters.

    Parameters
    ----------
    kernel : "rbf" or "matern32".
    ard : one lengthscale per feature instead of one shared.
    lengthscale_init : starting lengthscale; None: sqrt(2 * total feature variance), the typical distance
        between two samples (about the median pairwise distance).
    noise_init : starting noise variance as a fraction of the target variance.
    n_restarts : random starts in addition to the data-based one; 3 for isotropic kernels too (one start lost a
        Matern fit's optimum by tens of nats: ``benchmarks/results/gp_engine.md``).
    max_iter : L-BFGS iterations per run.
    time_budget_s : wall-time budget for the optimisation (None: unbounded); not deterministic, see Work.
    jitter : first diagonal jitter (relative to the signal variance) tried when a Cholesky fails.
    random_state : seed for the restarts and the subsets.
    normalize_y : centre and scale the targets (weighted) before fitting; else a zero-mean prior.
    max_train_samples : keep a random subset of at most this many samples (None: all).
    pilot_size : smallest subset for the restart stage (0: everything at full size).
    max_evals_full : work cap in full-size evaluations (see Work above; None: until converged). The default,
        20, leaves the benchmark's fits at or above scikit-learn's likelihood (``benchmarks/bench_gp.py``); the
        sweep passes less (see models.py).
    n_threads : BLAS/LAPACK threads while fitting (threadpoolctl); None leaves the process setting. Default 1:
        the sweep runs cells in parallel, and OpenBLAS threads fighting over busy cores make fits several times
        slower (``benchmarks/results/gp_engine.md``).
    """

    def __init__(self, *, kernel: str = "rbf", ard: bool = False, lengthscale_init: float | None = None,
                 noise_init: float = 0.1, n_restarts: int = 3, max_iter: int = 200,
                 time_budget_s: float | None = None, jitter: float = 1e-8, random_state: int | None = 0,
                 normalize_y: bool = True, max_train_samples: int | None = None, pilot_size: int = 200,
                 n_threads: int | None = 1, max_evals_full: float | None = 20.0) -> None:
        self.kernel = kernel
        self.ard = ard
        self.lengthscale_init = lengthscale_init
        self.noise_init = noise_init
        self.n_restarts = n_restarts
        self.max_iter = max_iter
        self.time_budget_s = time_budget_s
        self.jitter = jitter
        self.random_state = random_state
        self.normalize_y = normalize_y
        self.max_train_samples = max_train_samples
        self.pilot_size = pilot_size
        self.n_threads = n_threads
        self.max_evals_full = max_evals_full

    def __sklearn_tags__(self) -> Any:
        tags = super().__sklearn_tags__()
        tags.target_tags.multi_output = True
        return tags

    # -- fitting ---------------------------------------------------------------------------------------------

    def fit(self, X: npt.ArrayLike, y: npt.ArrayLike, sample_weight: npt.ArrayLike | None = None
            ) -> GaussianProcess:
        """Fit the hyper-parameters and the posterior; returns self."""
        t_start = time.perf_counter()
        self._check_params()
        Xa, ya = validate_data(self, X, y, multi_output=True, y_numeric=True, dtype=np.float64)
        w = _check_sample_weight(sample_weight, Xa, dtype=np.float64, ensure_non_negative=True)
        if not w.sum() > 0:
            raise ValueError("sample_weight sums to zero: give at least one sample a positive weight")
        rng = check_random_state(self.random_state)
        y_2d = ya.ndim == 2
        Y = ya.reshape(len(ya), -1).astype(np.float64)
        keep = np.flatnonzero(w > 0)  # weight 0 = infinite noise: the sample carries no information
        if self.max_train_samples is not None and len(keep) > self.max_train_samples:
            keep = np.sort(rng.choice(keep, size=self.max_train_samples, replace=False))
        Xa, Y, w = np.ascontiguousarray(Xa[keep]), Y[keep], w[keep]
        n, d = Xa.shape

        if self.normalize_y:
            y_mean = np.average(Y, axis=0, weights=w)
            y_scale = np.sqrt(np.average((Y - y_mean) ** 2, axis=0, weights=w))
            y_scale[y_scale <= 1e-12 * np.maximum(np.abs(y_mean), 1.0)] = 1.0
            s2_0 = 1.0
        else:
            y_mean, y_scale = np.zeros(Y.shape[1]), np.ones(Y.shape[1])
            s2_0 = float(np.average(Y**2, axis=0, weights=w).mean()) or 1.0
        Ys = np.ascontiguousarray((Y - y_mean) / y_scale)

        bounds = self._bounds(Xa, w)
        starts = [np.clip(x, *bounds) for x in self._starts(Xa, w, rng)]
        stages = self._stages(n, rng)
        from ladpipe.learn import _gp_torch  # torch only now: importing this module stays light

        # the budget is for the optimisation: the first fit's torch import (about 1 s) is not part of it
        deadline = None if self.time_budget_s is None else time.perf_counter() + self.time_budget_s

        limit = self.max_evals_full
        budget = _gp_torch.Budget(limit, reserve=0.0 if limit is None else min(_FINAL_RESERVE, 0.5 * limit))
        with threadpool_limits(limits=self.n_threads), _gp_torch.small_pages():
            result = _gp_torch.fit_hyperparameters(
                Xa, Ys, w, starts, stages=stages, kernel=self.kernel, ard=self.ard,
                s2_bounds=(s2_0 * math.exp(-12.0), s2_0 * math.exp(8.0)), jitter=self.jitter,
                max_iter=self.max_iter, deadline=deadline, budget=budget, bounds=bounds)
            signal_var = float(result.signal_var)
            lengthscale = np.exp(result.theta[:-1]) * np.ones(d)
            noise_var = float(signal_var * np.exp(result.theta[-1]))
            factor = result.factor
            if factor is None:  # the final stage never ran (time budget): factor here
                factor = self._factor(Xa, Ys, w, lengthscale=lengthscale, signal_var=signal_var,
                                      noise_var=noise_var)
        reports = result.reports
        self._set_posterior(Xa, w, factor, lengthscale=lengthscale, signal_var=signal_var, noise_var=noise_var,
                            y_mean=y_mean, y_scale=y_scale, y_2d=y_2d)
        self.n_iter_ = sum(r.iters for r in reports)
        self.fit_report_ = [vars(r) for r in reports]
        self.fit_time_s_ = time.perf_counter() - t_start
        return self

    def _set_posterior(self, Xa: npt.NDArray[np.float64], w: npt.NDArray[np.float64], factor: Any, *,
                       lengthscale: npt.NDArray[np.float64], signal_var: float, noise_var: float,
                       y_mean: npt.NDArray[np.float64], y_scale: npt.NDArray[np.float64], y_2d: bool) -> None:
        """The fitted state (see the class docstring) from the training rows, their factor and hyper-parameters."""
        self.X_train_ = Xa
        self.alpha_ = factor.alpha if y_2d else factor.alpha[:, 0]
        self.L_ = factor.L
        self._sparse: Any = None
        self.n_conditioned_ = int(Xa.shape[0])
        self.sparse_ = False
        self.lengthscale_ = lengthscale
        self.signal_var_ = signal_var
        self.noise_var_ = noise_var
        self.jitter_ = factor.jitter
        self.train_noise_ = noise_var / w + factor.jitter
        self.y_mean_: float | npt.NDArray[np.float64] = y_mean.copy() if y_2d else float(y_mean[0])
        self.y_scale_: float | npt.NDArray[np.float64] = y_scale.copy() if y_2d else float(y_scale[0])
        self.log_marginal_likelihood_value_ = factor.lml
        self._Z_train = Xa / lengthscale  # cached for predict: one-row predictions cost half as much
        self._sq_train = (self._Z_train**2).sum(1)

    def fit_fixed(self, X: npt.ArrayLike, y: npt.ArrayLike, sample_weight: npt.ArrayLike | None = None, *,
                  lengthscale: npt.ArrayLike, signal_var: float, noise_var: float, y_mean: Any, y_scale: Any
                  ) -> GaussianProcess:
        """The posterior on these rows at given hyper-parameters and target scaling (no optimisation); returns self.

        What a capped fit's hyper-parameters give on more rows: the sweep's row-cap check
        (:mod:`ladpipe.learn.caps`) conditions on rows a marginal-likelihood fit at that size would cost too much
        to optimise on.
        """
        t_start = time.perf_counter()
        Xa, ya = validate_data(self, X, y, multi_output=True, y_numeric=True, dtype=np.float64)
        w = _check_sample_weight(sample_weight, Xa, dtype=np.float64, ensure_non_negative=True)
        keep = np.flatnonzero(w > 0)
        Xa, w = np.ascontiguousarray(Xa[keep]), w[keep]
        y_2d = ya.ndim == 2
        Y = ya.reshape(len(ya), -1).astype(np.float64)[keep]
        mean = np.broadcast_to(np.asarray(y_mean, dtype=np.float64), (Y.shape[1],))
        scale = np.broadcast_to(np.asarray(y_scale, dtype=np.float64), (Y.shape[1],))
        Ys = np.ascontiguousarray((Y - mean) / scale)
        ls = np.asarray(lengthscale, dtype=np.float64) * np.ones(Xa.shape[1])
        with threadpool_limits(limits=self.n_threads):
            factor = self._factor(Xa, Ys, w, lengthscale=ls, signal_var=float(signal_var),
                                  noise_var=float(noise_var))
        self._set_posterior(Xa, w, factor, lengthscale=ls, signal_var=float(signal_var), noise_var=float(noise_var),
                            y_mean=mean, y_scale=scale, y_2d=y_2d)
        self.n_iter_ = 0
        self.fit_report_ = []
        self.fit_time_s_ = time.perf_counter() - t_start
        return self

    @property
    def L_(self) -> npt.NDArray[np.float64]:  # noqa: N802 (scikit-learn's fitted-attribute name)
        """Lower-triangular factor of the matrix A whose inverse gives the std (see the class docstring).

        After a projected :meth:`condition` it is built from the posterior's parts on first use: only the std
        needs it, and the sweep scores means.
        """
        L = self.__dict__.get("_L")
        if L is None:
            parts = self.__dict__.get("_sparse")
            if parts is None:
                raise AttributeError("L_")  # not fitted (what hasattr and check_is_fitted expect)
            from ladpipe.learn._gp_sparse import std_factor

            with threadpool_limits(limits=self.n_threads):
                L = std_factor(parts.Lz, parts.Q)
            self._L = L
        return np.asarray(L)

    @L_.setter
    def L_(self, value: npt.NDArray[np.float64]) -> None:  # noqa: N802
        self._L = value

    def condition(self, X: npt.ArrayLike, y: npt.ArrayLike, sample_weight: npt.ArrayLike | None = None, *,
                  max_exact: int = 0, n_inducing: int | None = None) -> GaussianProcess:
        """The posterior on every row of ``X`` (positive weight) at the fitted hyper-parameters; returns self.

        Why: the marginal likelihood is optimised on a capped subset (its cost grows as n^3 per evaluation), but
        the posterior can use every row. Exact (as :meth:`fit_fixed` at these hyper-parameters) when the rows
        number at most ``max(max_exact, len(X_train_))``; else the projected-process posterior with the rows
        conditioned on so far (``X_train_``, the hyper-parameters' subset) as inducing points
        (:mod:`ladpipe.learn._gp_sparse`): the mean costs m kernel evaluations per prediction and the std
        keeps the exact GP's form, so an artifact conditioned on all n rows costs the wheelchair what one on
        the m rows did. ``X_train_`` stays the m inducing points; ``n_conditioned_`` is n, ``sparse_`` True.
        ``n_inducing`` keeps a seeded subset (``random_state``) of that many of them: hyper-parameters from more
        rows at the chair's cost of fewer points (what limits the fit is the hyper-parameters' rows more than the
        inducing points: ``benchmarks/results/scaling.md``).
        """
        if n_inducing is not None and n_inducing < 1:
            raise ValueError(f"n_inducing={n_inducing!r} must be at least 1 or None")
        check_is_fitted(self)
        Xa, ya = validate_data(self, X, y, reset=False, multi_output=True, y_numeric=True, dtype=np.float64)
        w = _check_sample_weight(sample_weight, Xa, dtype=np.float64, ensure_non_negative=True)
        keep = np.flatnonzero(w > 0)
        if keep.size == 0:
            raise ValueError("sample_weight sums to zero: give at least one sample a positive weight")
        y_2d = ya.ndim == 2
        if y_2d != (np.ndim(self.alpha_) == 2):
            raise ValueError("y must have the shape the GP was fitted on (1-D or 2-D)")
        if keep.size <= max(max_exact, self.X_train_.shape[0]):
            t_start, n_iter, report = self.fit_time_s_, self.n_iter_, self.fit_report_
            self.fit_fixed(Xa, ya, w, lengthscale=self.lengthscale_, signal_var=self.signal_var_,
                           noise_var=self.noise_var_, y_mean=self.y_mean_, y_scale=self.y_scale_)
            self.fit_time_s_, self.n_iter_, self.fit_report_ = t_start + self.fit_time_s_, n_iter, report
            return self
        t0 = time.perf_counter()
        from ladpipe.learn._gp_sparse import projected_posterior

        Xk, wk = Xa[keep], w[keep]
        Z = self.X_train_
        if n_inducing is not None and n_inducing < Z.shape[0]:
            pick = check_random_state(self.random_state).choice(Z.shape[0], n_inducing, replace=False)
            pick = np.sort(pick)
            Z = np.ascontiguousarray(Z[pick])
            self.X_train_, self.train_noise_ = Z, self.train_noise_[pick]
            self._Z_train = Z / self.lengthscale_
            self._sq_train = (self._Z_train**2).sum(1)
        mean = np.broadcast_to(np.asarray(self.y_mean_, dtype=np.float64), (1 if not y_2d else ya.shape[1],))
        scale = np.broadcast_to(np.asarray(self.y_scale_, dtype=np.float64), mean.shape)
        Ys = np.ascontiguousarray((ya.reshape(len(ya), -1)[keep] - mean) / scale)
        with threadpool_limits(limits=self.n_threads):
            post = projected_posterior(Z / self.lengthscale_, Xk / self.lengthscale_, Ys, wk,
                                       signal_var=self.signal_var_, noise_var=self.noise_var_,
                                       kernel=functools.partial(_kernel_scaled, signal_var=self.signal_var_,
                                                                kernel=self.kernel),
                                       step=self.jitter)
        self.alpha_ = post.alpha if y_2d else post.alpha[:, 0]
        self.__dict__.pop("_L", None)
        self._sparse = post
        self.jitter_ = post.jitter
        self.n_conditioned_ = int(keep.size)
        self.sparse_ = True
        self.fit_time_s_ += time.perf_counter() - t0
        return self

    def _check_params(self) -> None:
        if self.kernel not in KERNELS:
            raise ValueError(f"kernel={self.kernel!r} is not known; use one of {', '.join(KERNELS)}")
        for name in ("noise_init", "jitter"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}={getattr(self, name)!r} must be positive")
        if self.lengthscale_init is not None and not self.lengthscale_init > 0:
            raise ValueError(f"lengthscale_init={self.lengthscale_init!r} must be positive or None")
        if self.n_restarts < 0 or self.max_iter < 1 or self.pilot_size < 0:
            raise ValueError("n_restarts and pilot_size must be >= 0 and max_iter >= 1")
        if self.n_threads is not None and self.n_threads < 1:
            raise ValueError(f"n_threads={self.n_threads!r} must be >= 1 or None")
        if self.max_evals_full is not None and not self.max_evals_full > 0:
            raise ValueError(f"max_evals_full={self.max_evals_full!r} must be positive or None")
        if self.time_budget_s is not None and not self.time_budget_s > 0:
            raise ValueError(f"time_budget_s={self.time_budget_s!r} must be positive or None")

    def _starts(self, X: npt.NDArray[np.float64], w: npt.NDArray[np.float64], rng: np.random.RandomState
                ) -> list[npt.NDArray[np.float64]]:
        """Starting log parameters: the data-based one, then ``n_restarts`` random perturbations of it."""
        if self.lengthscale_init is not None:
            l0 = float(self.lengthscale_init)
        else:
            var = np.average((X - np.average(X, axis=0, weights=w)) ** 2, axis=0, weights=w)
            l0 = math.sqrt(2.0 * float(var.sum())) or 1.0
        n_l = X.shape[1] if self.ard else 1
        base = np.concatenate([np.full(n_l, math.log(l0)), [math.log(self.noise_init)]])
        spread = np.concatenate([np.full(n_l, 1.5), [2.3]])  # half-widths in log units
        starts = [base]
        for _ in range(self.n_restarts):
            starts.append(base + rng.uniform(-1.0, 1.0, size=base.size) * spread)
        return starts

    def _bounds(self, X: npt.NDArray[np.float64], w: npt.NDArray[np.float64]
                ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """The box for the log parameters: wide and relative to the data, so that every exp stays finite.

        Lengthscales from e^-10 times a feature's own spread (sqrt(2 var); for an isotropic kernel, or a
        constant feature, the whole data's) to e^10 times the whole data's spread, far past where a feature
        stops mattering (D changes by < 1e-8); the noise-to-signal ratio from its floor (``_NOISE_FLOOR``: keeps
        the condition number of Ky below about n / floor) to e^20 times the largest weight. (The profiled
        signal variance is clipped to e^-12 .. e^8 times the target's.) Without the box L-BFGS stepped log
        lengthscales to -153 and +451 on a 67-feature ARD fit and overflowed (see ``_gp_torch``).
        """
        var = np.average((X - np.average(X, axis=0, weights=w)) ** 2, axis=0, weights=w)
        spread_all = math.sqrt(2.0 * float(var.sum())) or 1.0
        if self.lengthscale_init is not None:  # a user's start stays well inside the box
            spread_all = max(spread_all, float(self.lengthscale_init))
        if self.ard:
            spread = np.sqrt(2.0 * var)
            spread[~(spread > 1e-12 * spread_all)] = spread_all  # constant feature: its lengthscale is moot
        else:
            spread = np.array([spread_all])
        if self.lengthscale_init is not None:
            spread = np.minimum(spread, float(self.lengthscale_init))
        lower = np.concatenate([np.log(spread) - 10.0, [math.log(_NOISE_FLOOR)]])
        upper = np.concatenate([np.full(spread.size, math.log(spread_all) + 10.0),
                                [math.log(max(float(w.max()), 1.0)) + 20.0]])
        return lower, upper

    def _stages(self, n: int, rng: np.random.RandomState) -> list[npt.NDArray[np.intp]]:
        """Nested training subsets, halving from n/2 while at least ``pilot_size``, then all samples in order.

        Halving brings the start closer to the full-size optimum for the same cost per stage than fewer, larger
        steps (``benchmarks/results/gp_engine.md``).
        """
        sizes: list[int] = []
        m = n // _STAGE_GROWTH
        while self.pilot_size > 0 and m >= self.pilot_size:
            sizes.insert(0, m)
            m //= _STAGE_GROWTH
        perm = rng.permutation(n) if sizes else np.arange(n)
        return [np.sort(perm[:m]) for m in sizes] + [np.arange(n)]

    def _factor(self, X: npt.NDArray[np.float64], Y: npt.NDArray[np.float64], w: npt.NDArray[np.float64], *,
                lengthscale: npt.NDArray[np.float64], signal_var: float, noise_var: float) -> Any:
        """The fitted factor in numpy (used when the budget ended before the full-size stage)."""
        from ladpipe.learn._gp_sparse import jittered_cholesky
        from ladpipe.learn._gp_torch import Factor

        n = len(X)
        Ky = kernel_matrix(X, X, lengthscale, signal_var, self.kernel)
        Ky[np.diag_indices(n)] += noise_var / w
        L, added = jittered_cholesky(Ky, first=0.0, step=self.jitter * signal_var, what="the kernel matrix",
                                     fix="try a larger jitter or noise_init")
        alpha = linalg.cho_solve((L, True), Y, check_finite=False)
        # log_marginal_likelihood's formula on this factor (it would build and factor Ky a second time)
        k = Y.shape[1]
        lml = (-0.5 * float((Y * alpha).sum()) - k * float(np.log(np.diag(L)).sum()) - 0.5 * n * k * _LOG_2PI)
        return Factor(L, alpha, added, lml)

    # -- prediction --------------------------------------------------------------------------------------------

    def predict(self, X: npt.ArrayLike, return_std: bool = False) -> Any:
        """Posterior mean, and with ``return_std`` the posterior std of the latent function (noise excluded)."""
        check_is_fitted(self)
        if (isinstance(X, np.ndarray) and X.dtype == np.float64 and X.ndim == 2 and X.shape[0] > 0
                and X.shape[1] == self.n_features_in_ and not hasattr(self, "feature_names_in_")
                and np.isfinite(X).all()):
            Xa = X  # fast path for the per-sample loop: validate_data costs more than the kernel row
        else:
            Xa = validate_data(self, X, reset=False, dtype=np.float64)
        Zt = getattr(self, "_Z_train", None)
        if Zt is None:  # state set by hand (e.g. loaded from an export)
            Ks = kernel_matrix(Xa, self.X_train_, self.lengthscale_, self.signal_var_, self.kernel)
        else:
            Ks = _kernel_scaled(Xa / self.lengthscale_, Zt, self._sq_train, self.signal_var_, self.kernel)
        mean = Ks @ self.alpha_ * self.y_scale_ + self.y_mean_
        if not return_std:
            return mean
        V = linalg.solve_triangular(self.L_, Ks.T, lower=True, check_finite=False)
        sd = np.sqrt(np.maximum(self.signal_var_ - np.einsum("ij,ij->j", V, V), 0.0))
        std = sd[:, None] * self.y_scale_ if self.alpha_.ndim == 2 else sd * self.y_scale_
        return mean, std
