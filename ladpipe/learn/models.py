"""The model registry: every learning algorithm of the sweep, with its factory and declared search space.

All models honour ``sample_weight`` in ``fit``. Models are plain scikit-learn estimators (or the GP engine's
estimator from :mod:`ladpipe.learn.gp`, imported lazily), so their fitted attributes are the library's own.

Names and choices (the 2019 paper's Table I columns):

- ``LR``, ``Lasso``, ``Ridge``: linear regression; Lasso/Ridge ``alpha`` chosen by the sweep's cross-validation.
- ``GP-SE``, ``GP-Matern32``, ``GP-Matern32-ARD``: hyper-parameters from the marginal likelihood, no Optuna loop;
  the fit's compute cap ``max_evals_full`` (deterministic, see :mod:`ladpipe.learn.gp`) is the sweep's
  ``gp_evals`` / ``gp_evals_ard`` per tuning fit and ``gp_final_evals`` in the final fit, recorded with the cell's
  hyper-parameters; the final fit's posterior conditions
  on every training row (:meth:`ladpipe.learn.gp.GaussianProcess.condition`).
- ``SVR-Linear`` (scikit-learn's ``LinearSVR``), ``SVR-Gauss``, ``SVR-Poly`` (``SVR``, C bounded, iterations capped).
- ``RandomForest``; ``GradBoost``: scikit-learn's histogram gradient boosting (shallow trees, squared error) on
  unweighted quantile bins (:mod:`ladpipe.learn.boosting`).

Tuning work is bounded by counts, not clocks (``ModelSpec.tune_fixed``, applied to every tuning fit only), so a
cell's result never depends on the machine's speed or load: libsvm stops after :data:`TUNE_SVR_MAX_ITER`
iterations while tuning (an ill-conditioned point, large C or a steep polynomial kernel, would otherwise run to
the 200,000-iteration cap: 1.3 s per fold on 19 features, 2.5-3.4 s on 259); RandomForest tunes
``min_samples_leaf`` with :data:`TUNE_FOREST_TREES` trees and is fitted with :data:`FOREST_TREES` (more trees
never hurt a forest in expectation, so their count is a cost, not a hyper-parameter worth a trial).

Beyond the 2019 grid (``ModelSpec.grid`` False: not in :data:`GRID_MODELS`, the 11 columns a ``null`` model
list means), ``GP-SE-ARD`` is the 2016 one-shot paper's reference model (section IV): squared exponential with
automatic relevance determination, length-scales initialised "to the equivalent of 10 s", then fitted by maximum
likelihood. The paper's inputs are not time, so "10 s" is read as the input-space distance the features cover in
10 s of driving. The cell standardises every feature (unit variance), and for a stationary signal with unit
variance the mean squared change over a lag ``tau`` is ``2 * (1 - rho(tau))``; the driving signals decorrelate
within a few seconds (a lap takes about 45 s), so at 10 s ``rho`` is about 0 and the per-axis distance is
``sqrt(2)``: :data:`TEN_SECOND_LENGTHSCALE`, the same start on every axis.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from sklearn.base import BaseEstimator
from sklearn.ensemble import RandomForestRegressor
from sklearn.linear_model import Lasso, LinearRegression, Ridge
from sklearn.multioutput import MultiOutputRegressor
from sklearn.svm import SVR, LinearSVR

from ladpipe.learn.boosting import BinnedGradientBoosting
from ladpipe.learn.errors import ModelUnavailableError
from ladpipe.learn.space import Float, Int, Param

__all__ = ["FOREST_TREES", "GP_MAX_TRAIN", "GRID_MODELS", "MODELS", "SVR_MAX_ITER", "TEN_SECOND_LENGTHSCALE",
           "TUNE_FOREST_TREES", "TUNE_SVR_MAX_ITER", "ModelSpec", "make_model"]

Factory = Callable[[Mapping[str, Any], int], BaseEstimator]
Tuning = Literal["optuna", "marginal-likelihood", "none"]


@dataclass(frozen=True)
class ModelSpec:
    """A named model: ``factory(params, seed)`` builds an unfitted estimator for a point of ``space``.

    ``tuning`` says where hyper-parameters come from; ``max_train`` caps the rows of the final fit (None = all);
    ``multi_output`` says whether the estimator takes a 2-D target itself (else it is wrapped per target);
    ``grid`` whether it is one of the 2019 paper's Table I columns (:data:`GRID_MODELS`); ``tune_fixed`` settings
    go to every tuning fit (deterministic work bounds, see the module docstring), never to the final fit;
    ``kernel_svr``: a scikit-learn ``SVR`` whose tuning fits take their kernel from the fold's cached inner
    products (:func:`ladpipe.learn.tuning.cross_validate`).
    """

    name: str
    factory: Factory
    space: Mapping[str, Param] = field(default_factory=dict)
    tuning: Tuning = "optuna"
    max_train: int | None = None
    multi_output: bool = False
    note: str = ""
    grid: bool = True
    tune_fixed: Mapping[str, Any] = field(default_factory=dict)
    kernel_svr: bool = False


def _lr(p: Mapping[str, Any], seed: int) -> BaseEstimator:
    return LinearRegression()


def _lasso(p: Mapping[str, Any], seed: int) -> BaseEstimator:
    return Lasso(alpha=p.get("alpha", 1e-2), max_iter=5000, tol=1e-4, random_state=seed)


def _ridge(p: Mapping[str, Any], seed: int) -> BaseEstimator:
    return Ridge(alpha=p.get("alpha", 1.0))


#: Standardised-feature distance covered in 10 s of driving (see the module docstring): GP-SE-ARD's start.
TEN_SECOND_LENGTHSCALE = math.sqrt(2.0)


def _gp(kernel: str, ard: bool, lengthscale_init: float | None = None) -> Factory:
    def factory(p: Mapping[str, Any], seed: int) -> BaseEstimator:
        try:
            from ladpipe.learn.gp import GaussianProcess  # lazy: the GP engine is its own module
        except ImportError as err:
            raise ModelUnavailableError(
                f"GP engine not available ({err})", path="ladpipe/learn/gp.py",
                fix="install or finish ladpipe.learn.gp.GaussianProcess; other cells are unaffected",
            ) from err
        est: BaseEstimator = GaussianProcess(kernel=kernel, ard=ard, lengthscale_init=lengthscale_init,
                                              random_state=seed)
        if "max_evals_full" in p:
            est.set_params(max_evals_full=float(p["max_evals_full"]))
        return est
    return factory


#: Rows of the grid GPs' marginal-likelihood fit, whose cost grows as n^3: 3,000, not 2,000, because hyper-parameters
#: fitted on more rows predict better (benchmarks/results/scaling.md); the posterior then conditions on every
#: training row through 2,000 of them as inducing points (``SweepParams.gp_condition_all``, ``gp_inducing``), so the
#: artifact's size and the chair's tick stay those of 2,000 points. What the cap costs in test RMSE is measured on
#: every run (``metrics.json`` ``cap_cost``, :mod:`ladpipe.learn.caps`).
GP_MAX_TRAIN = 3000
SVR_MAX_ITER = 200_000  # caps libsvm's worst final fits (large C, tiny epsilon) at a few seconds
#: libsvm iterations per tuning fit (1,500 rows): well-conditioned points converge in 2,000-25,000.
TUNE_SVR_MAX_ITER = 50_000
#: Trees of every RandomForest tuning fit, and of the final fit.
TUNE_FOREST_TREES = 16
FOREST_TREES = 100


def _svr_linear(p: Mapping[str, Any], seed: int) -> BaseEstimator:
    return LinearSVR(C=p.get("C", 1.0), epsilon=p.get("epsilon", 0.0), loss="squared_epsilon_insensitive",
                     dual=False, max_iter=2000, random_state=seed)


def _svr_gauss(p: Mapping[str, Any], seed: int) -> BaseEstimator:
    return SVR(kernel="rbf", C=p.get("C", 1.0), epsilon=p.get("epsilon", 0.1), gamma=p.get("gamma", "scale"),
               cache_size=500, max_iter=p.get("max_iter", SVR_MAX_ITER))


def _svr_poly(p: Mapping[str, Any], seed: int) -> BaseEstimator:
    return SVR(kernel="poly", C=p.get("C", 1.0), epsilon=p.get("epsilon", 0.1), gamma=p.get("gamma", "scale"),
               degree=p.get("degree", 3), coef0=p.get("coef0", 1.0), cache_size=500,
               max_iter=p.get("max_iter", SVR_MAX_ITER))


def _forest(p: Mapping[str, Any], seed: int) -> BaseEstimator:
    # A third of the features per split: MATLAB TreeBagger's regression default (the paper's tool).
    return RandomForestRegressor(n_estimators=p.get("n_estimators", FOREST_TREES),
                                 min_samples_leaf=p.get("min_samples_leaf", 5), max_features=1 / 3, n_jobs=1,
                                 random_state=seed)


def _boost(p: Mapping[str, Any], seed: int) -> BaseEstimator:
    return BinnedGradientBoosting(max_iter=p.get("max_iter", 100), learning_rate=p.get("learning_rate", 0.1),
                                  min_samples_leaf=p.get("min_samples_leaf", 20), max_depth=3, max_bins=64,
                                  random_state=seed)


_EPS = Float(1e-3, 0.3, log=True)

MODELS: dict[str, ModelSpec] = {
    spec.name: spec
    for spec in (
        ModelSpec("LR", _lr, tuning="none", multi_output=True),
        ModelSpec("Lasso", _lasso, {"alpha": Float(1e-5, 1.0, log=True)}, multi_output=True),
        ModelSpec("Ridge", _ridge, {"alpha": Float(1e-3, 1e4, log=True)}, multi_output=True),
        ModelSpec("GP-SE", _gp("rbf", False), tuning="marginal-likelihood", max_train=GP_MAX_TRAIN,
                  multi_output=True),
        ModelSpec("GP-Matern32", _gp("matern32", False), tuning="marginal-likelihood", max_train=GP_MAX_TRAIN,
                  multi_output=True),
        ModelSpec("GP-Matern32-ARD", _gp("matern32", True), tuning="marginal-likelihood", max_train=GP_MAX_TRAIN,
                  multi_output=True),
        ModelSpec("SVR-Linear", _svr_linear, {"C": Float(1e-4, 10.0, log=True), "epsilon": Float(0.0, 0.3)},
                  note="scikit-learn LinearSVR (primal, squared epsilon-insensitive loss)"),
        ModelSpec("SVR-Gauss", _svr_gauss, {"C": Float(1e-2, 30.0, log=True), "epsilon": _EPS,
                                            "gamma": Float(1e-4, 1.0, log=True)}, max_train=3000,
                  tune_fixed={"max_iter": TUNE_SVR_MAX_ITER}, kernel_svr=True),
        ModelSpec("SVR-Poly", _svr_poly, {"C": Float(1e-2, 10.0, log=True), "epsilon": _EPS,
                                          "gamma": Float(1e-3, 0.3, log=True), "degree": Int(2, 3),
                                          "coef0": Float(0.0, 1.0)}, max_train=3000,
                  tune_fixed={"max_iter": TUNE_SVR_MAX_ITER}, kernel_svr=True),
        ModelSpec("RandomForest", _forest, {"min_samples_leaf": Int(2, 50, log=True)}, max_train=3000,
                  multi_output=True, tune_fixed={"n_estimators": TUNE_FOREST_TREES},
                  note=f"max_features 1/3 (MATLAB TreeBagger's default); {FOREST_TREES} trees, tuned with "
                       f"{TUNE_FOREST_TREES}"),
        ModelSpec("GradBoost", _boost, {"max_iter": Int(20, 200, log=True),
                                        "learning_rate": Float(0.01, 0.3, log=True),
                                        "min_samples_leaf": Int(5, 100, log=True)},
                  note="scikit-learn HistGradientBoostingRegressor on unweighted quantile bins "
                       "(ladpipe.learn.boosting), max_depth 3, 64 bins, squared error"),
        ModelSpec("GP-SE-ARD", _gp("rbf", True, TEN_SECOND_LENGTHSCALE), tuning="marginal-likelihood",
                  max_train=3000, multi_output=True, grid=False,
                  note="the 2016 one-shot paper's GP: squared exponential, ARD, length-scales started at "
                       "sqrt(2) standardised units (10 s of driving), maximum likelihood"),
    )
}

#: The 2019 paper's 11 Table I columns, in registry order: what a ``null`` model list means (14 x 11 = 154 cells).
GRID_MODELS: tuple[str, ...] = tuple(name for name, spec in MODELS.items() if spec.grid)


def make_model(name: str, params: Mapping[str, Any], seed: int, n_targets: int = 1) -> BaseEstimator:
    """An unfitted estimator for model ``name`` at ``params`` (wrapped per target if it is single-output)."""
    spec = MODELS[name]
    est = spec.factory(params, seed)
    if n_targets > 1 and not spec.multi_output:
        return MultiOutputRegressor(est)
    return est
