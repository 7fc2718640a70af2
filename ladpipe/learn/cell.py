"""One cell of the grid: a reducer and a model, tuned on the training courses and scored per course split.

The fitted cell is always ``Pipeline([("reduce", reducer), ("scale", StandardScaler()), ("model", model)])``:
the reducer (``ladpipe.learn.reducers`` / ``autoencoder``, plain numpy fitted state), a standard scaler on
the reduced features, and the model (``ladpipe.learn.models``). The reducer and the scaler are fitted on
training rows only (the fold's training rows while tuning); the test course is touched only by ``predict``.
The model may be fitted on a seeded subsample of those rows (``SweepParams.fit_cap``; ``tune_max_train`` while
tuning); a GP's final fit then conditions on every row (``SweepParams.gp_condition_all``).
For ``GradBoost`` the model step is the fitted ``HistGradientBoostingRegressor`` itself (splits on raw values).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler

from ladpipe.arrays import F64, I64
from ladpipe.dataset.model import Dataset
from ladpipe.errors import LadpipeError
from ladpipe.io import atomic_path, jsonable, write_npz
from ladpipe.learn.autoencoder import Autoencoder
from ladpipe.learn.boosting import BinnedGradientBoosting
from ladpipe.learn.cache import REDUCER_FILES, array_digest, code_version, digest, load_state, save_state
from ladpipe.learn.config import SweepParams
from ladpipe.learn.evaluate import block_bootstrap_ci, grid_rate_hz, rmse, rmse_by
from ladpipe.learn.folds import leave_one_group_out, make_folds
from ladpipe.learn.models import MODELS, make_model
from ladpipe.learn.reducers import ScanReducer
from ladpipe.learn.registry import EXPENSIVE, make_reducer
from ladpipe.learn.space import space_doc
from ladpipe.learn.threads import single_thread
from ladpipe.learn.tuning import FoldData, TuneResult, _fit, tune

__all__ = ["cell_name", "cell_record", "evaluate_cell", "fit_cell", "fit_features", "fit_pipeline", "fit_reducer",
           "fitted_summary", "fixed_params", "subsample", "target", "warm_reducer"]


class _Phases:
    """Wall-clock and process CPU seconds per phase of a cell; CPU is what the cell cost whatever else runs on
    the machine (one BLAS thread per cell, see :mod:`ladpipe.learn.threads`)."""

    def __init__(self) -> None:
        self.wall: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self._last = (time.perf_counter(), time.process_time())

    def mark(self, name: str) -> None:
        """Close phase ``name``: the time since the previous mark (or the start)."""
        now = (time.perf_counter(), time.process_time())
        self.wall[name] = now[0] - self._last[0]
        self.cpu[name] = now[1] - self._last[1]
        self._last = now

    def record(self, info: dict[str, Any]) -> None:
        """Add the phases to ``info["seconds"]`` (wall) and ``info["cpu_seconds"]``, totals included."""
        for key, phases in (("seconds", self.wall), ("cpu_seconds", self.cpu)):
            done = info.setdefault(key, {})
            done.update(phases)
            done["total"] = sum(v for k, v in done.items() if k != "total")


def cell_name(reducer: str, model: str) -> str:
    """The cell's file-safe name, e.g. ``SubSamp16__GP-SE``."""
    return f"{reducer}__{model}"


def target(y: F64) -> F64:
    return y[:, 0] if y.ndim == 2 and y.shape[1] == 1 else y


def subsample(rows: I64, cap: int | None, seed: int) -> I64:
    if cap is None or rows.size <= cap:
        return rows
    return np.sort(np.random.default_rng(seed).choice(rows, cap, replace=False))


def fit_reducer(name: str, X: F64, *, n_scan: int, seed: int, cache_dir: Path | None = None
                ) -> ScanReducer:
    """Fit reducer ``name`` on ``X``; autoencoders are cached by content under ``cache_dir``."""
    reducer = make_reducer(name, n_scan, seed)
    if cache_dir is None or name not in EXPENSIVE or not isinstance(reducer, Autoencoder):
        return reducer.fit(X)
    key = digest([array_digest(X), reducer.get_params(), code_version(REDUCER_FILES)])
    path = cache_dir / "reducers" / f"{name}-{key[:24]}.npz"
    state = load_state(path)
    if state is not None:
        return reducer.set_state(state)
    reducer.fit(X)
    save_state(path, reducer.state())
    return reducer


def fit_features(reducer: str, X: F64, *, n_scan: int, seed: int, cache_dir: Path | None = None
                 ) -> tuple[ScanReducer, StandardScaler, F64]:
    """The reducer and the standard scaler fitted on these rows, and the rows' scaled reduced features."""
    red = fit_reducer(reducer, X, n_scan=n_scan, seed=seed, cache_dir=cache_dir)
    Z = red.transform(X)
    scaler = StandardScaler().fit(Z)
    return red, scaler, scaler.transform(Z)


def fit_pipeline(reducer: str, model: str, hyper: Mapping[str, Any], X: F64, y: F64, *,
                 w: F64, n_scan: int, seed: int, cache_dir: Path | None = None,
                 max_train: int | None = None, condition_all: bool = False,
                 n_inducing: int | None = None) -> Pipeline:
    """Fit reduce -> scale -> model on these (training) rows and return the fitted Pipeline.

    The model is fitted on at most ``max_train`` seeded random rows (None: all; callers pass the model's cap,
    :meth:`SweepParams.fit_cap`); the scaler sees them all, the reducer all or its own sample cap (autoencoders).
    With ``condition_all`` a model that can condition on more rows than it was fitted on (the GPs:
    :meth:`ladpipe.learn.gp.GaussianProcess.condition`) then conditions on every row at its fitted
    hyper-parameters, through the capped rows (or a seeded ``n_inducing`` of them) as inducing points.
    """
    y = target(y)
    red, scaler, Z = fit_features(reducer, X, n_scan=n_scan, seed=seed, cache_dir=cache_dir)
    rows = subsample(np.arange(X.shape[0], dtype=np.int64), max_train, seed)
    n_targets = 1 if y.ndim == 1 else y.shape[1]
    est = _fit(make_model(model, hyper, seed, n_targets), Z[rows], y[rows], w[rows])
    if condition_all and rows.size < X.shape[0] and hasattr(est, "condition"):
        est.condition(Z, y, w, n_inducing=n_inducing)
    if isinstance(est, BinnedGradientBoosting):  # its booster splits on raw features: a stock, exportable model
        est = est.booster_
    return Pipeline([("reduce", red), ("scale", scaler), ("model", est)])


def fixed_params(model: str, params: SweepParams, *, final: bool = False) -> dict[str, Any]:
    """Model settings the sweep fixes rather than tunes: the GP fits' deterministic compute cap, per tuning fit or
    (``final``) in the final fit (:meth:`SweepParams.final_evals`)."""
    spec = MODELS[model]
    if spec.tuning != "marginal-likelihood":
        return {}
    return {"max_evals_full": params.final_evals(model) if final else params.tune_evals(model)}


def _fold_data(reducer: str, train: Dataset, y: F64, folds: list[tuple[I64, I64]], *,
               params: SweepParams, cache_dir: Path | None) -> list[FoldData]:
    out: list[FoldData] = []
    for i, (tr, val) in enumerate(folds):
        red, scaler, Z_tr = fit_features(reducer, train.X[tr], n_scan=train.n_scan, seed=params.seed,
                                         cache_dir=cache_dir)
        keep = subsample(np.arange(tr.size, dtype=np.int64), params.tune_max_train, params.seed + i)
        out.append(FoldData(Z_tr[keep], y[tr][keep], train.weight[tr][keep],
                            scaler.transform(red.transform(train.X[val])), y[val]))
    return out


def _training_folds(train: Dataset, params: SweepParams) -> list[tuple[I64, I64]]:
    return make_folds(params.folds, train.session, train.t_ns, k=params.n_folds, gap=params.gap,
                      seed=params.seed)


def tune_cell(train: Dataset, reducer: str, model: str, params: SweepParams,
              cache_dir: Path | None = None) -> TuneResult:
    """Tune ``model`` on ``reducer``'s features with the training courses' folds."""
    y = target(train.y)
    folds = _fold_data(reducer, train, y, _training_folds(train, params), params=params, cache_dir=cache_dir)
    return tune(model, folds, trials=params.trials, seconds=params.seconds,
                trial_seconds=params.trial_seconds, startup_trials=params.startup_trials, seed=params.seed,
                fixed=fixed_params(model, params))


def fit_cell(dataset: Dataset, reducer: str, model: str, params: SweepParams | None = None, *,
             hyper: Mapping[str, Any] | None = None, cache_dir: Path | None = None
             ) -> tuple[Pipeline, dict[str, Any]]:
    """Fit one named cell on all training rows (tuning first unless ``hyper`` is given).

    Returns the fitted ``reduce -> scale -> model`` Pipeline and an info dict (hyper-parameters, budget,
    times).
    """
    params = params or SweepParams()
    train = dataset.subset(dataset.train_mask)
    if train.X.shape[0] == 0:
        raise ValueError("the dataset has no training rows")
    info: dict[str, Any] = {"reducer": reducer, "model": model, "seed": params.seed}
    phases = _Phases()
    if hyper is None:
        result = tune_cell(train, reducer, model, params, cache_dir)
        hyper = result.params
        info["tuning"] = _tuning_doc(result, model)
    hyper = {**fixed_params(model, params, final=True), **hyper}  # a given (e.g. the sweep's recorded) value wins
    info["hyper"] = dict(hyper)
    phases.mark("tune")
    pipe = fit_pipeline(reducer, model, hyper, train.X, train.y, w=train.weight, n_scan=train.n_scan,
                        seed=params.seed, cache_dir=cache_dir, max_train=params.fit_cap(model),
                        condition_all=params.gp_condition_all, n_inducing=params.gp_inducing)
    phases.mark("fit")
    phases.record(info)
    info["fitted"] = fitted_summary(pipe)
    return pipe, info


def _tuning_doc(result: TuneResult, model: str) -> dict[str, Any]:
    spec = MODELS[model]
    return {
        "method": spec.tuning if spec.space else "none",
        "space": space_doc(spec.space),
        "cv_rmse": result.cv_rmse,
        "trials_given": result.trials_given, "trials_run": result.trials_run,
        "trials_complete": result.trials_complete, "trials_pruned": result.trials_pruned,
        "seconds_given": result.seconds_given, "seconds_used": result.seconds_used,
        "history": jsonable(result.history),
    }


def fitted_summary(pipe: Pipeline) -> dict[str, Any]:
    """JSON-friendly fitted state: reduced width, the model's parameters and small fitted attributes."""
    red, est = pipe.named_steps["reduce"], pipe.named_steps["model"]
    attrs = {k: v for k, v in vars(est).items() if k.endswith("_") and not k.startswith("_")
             and (np.isscalar(v) or (isinstance(v, np.ndarray) and v.size <= 64) or isinstance(v, str))}
    if hasattr(est, "kernel_"):
        attrs["kernel_"] = str(est.kernel_)
    doc: dict[str, Any] = jsonable({"n_features_in": int(red.n_features_in_),
                                     "n_features_reduced": int(pipe.named_steps["scale"].n_features_in_),
                                     "model_params": est.get_params(deep=False), "model_attrs": attrs})
    if hasattr(est, "fit_fixed"):  # ladpipe's GP: its hyper-parameters, for the row-cap check (ladpipe.learn.caps)
        doc["gp"] = jsonable({"lengthscale": np.atleast_1d(est.lengthscale_).tolist(), "signal_var": est.signal_var_,
                              "noise_var": est.noise_var_, "y_mean": np.atleast_1d(est.y_mean_).tolist(),
                              "y_scale": np.atleast_1d(est.y_scale_).tolist(),
                              # the rows of its hyper-parameter fit (its cap; a sparse fit's inducing points),
                              # and the rows its posterior conditions on
                              "n_train": int(est.X_train_.shape[0]), "n_conditioned": int(est.n_conditioned_),
                              "sparse": bool(est.sparse_)})
    return doc


def evaluate_cell(dataset: Dataset, reducer: str, model: str, params: SweepParams,
                  cache_dir: Path | None = None, *, pred_path: Path | None = None) -> dict[str, Any]:
    """Tune, fit and score one cell: test RMSE (overall, per track, CI), CV RMSE, leave-one-course-out."""
    pipe, info = fit_cell(dataset, reducer, model, params, cache_dir=cache_dir)
    phases = _Phases()
    test = dataset.subset(dataset.test_mask)
    metrics: dict[str, Any] = {"cv_rmse": info["tuning"]["cv_rmse"], "n_train": int(dataset.train_mask.sum()),
                               "n_test": int(test.X.shape[0])}
    if test.X.shape[0]:
        y = target(test.y)
        pred = np.asarray(pipe.predict(test.X), dtype=np.float64).reshape(y.shape)
        if pred_path is not None:  # test-course predictions in dataset row order, for the report's figures
            with atomic_path(pred_path) as tmp:
                write_npz(tmp, {"pred": pred})
        rate = float(dataset.info.get("rate_hz") or grid_rate_hz(test.t_ns, test.session))
        block = max(1, round(params.block_seconds * rate))
        lo, hi = block_bootstrap_ci(y, pred, test.session, test.t_ns, block=block,
                                    resamples=params.bootstrap, seed=params.seed)
        metrics.update({
            "test_rmse": rmse(y, pred), "test_rmse_ci": [lo, hi],
            "test_rmse_help": rmse(y[test.help], pred[test.help]) if test.help.any() else None,
            "test_rmse_by_track": rmse_by(y, pred, test.track),
            "test_rmse_by_session": rmse_by(y, pred, test.session),
        })
    steady = dataset.test_training_delay
    if steady is not None and steady.X.shape[0]:  # the same test sessions, paired with the training delay
        y_steady = target(steady.y)
        pred_steady = np.asarray(pipe.predict(steady.X), dtype=np.float64).reshape(y_steady.shape)
        metrics["test_rmse_training_delay"] = rmse(y_steady, pred_steady)
    phases.mark("evaluate")
    if params.loco:
        # at the tuning fits' compute cap, as they train on the tuning fits' rows
        hyper = {**info["hyper"], **fixed_params(model, params)}
        metrics["loco_rmse"] = _loco(dataset, reducer, model, hyper, params=params, cache_dir=cache_dir)
    phases.mark("loco")
    info["metrics"] = metrics
    phases.record(info)
    doc: dict[str, Any] = jsonable(info)
    return doc


def _loco(dataset: Dataset, reducer: str, model: str, hyper: Mapping[str, Any], *, params: SweepParams,
          cache_dir: Path | None) -> dict[str, float]:
    """Leave one training course out, with the tuned hyper-parameters (the test course is never used).

    Models here train on at most ``tune_max_train`` rows, as in tuning: a generalisation check, not the policy.
    """
    train = dataset.subset(dataset.train_mask)
    out: dict[str, float] = {}
    for course, tr, te in leave_one_group_out(train.course):
        pipe = fit_pipeline(reducer, model, hyper, train.X[tr], train.y[tr], w=train.weight[tr],
                            n_scan=train.n_scan, seed=params.seed, cache_dir=cache_dir,
                            max_train=params.loco_cap(model))
        y = target(train.y[te])
        out[course] = rmse(y, np.asarray(pipe.predict(train.X[te]), dtype=np.float64))
    if out:
        out["mean"] = float(np.mean(list(out.values())))
    return out


#: What a cell may raise and still leave the sweep going (recorded as the cell's error).
_CELL_ERRORS = (LadpipeError, ValueError, ArithmeticError, RuntimeError, MemoryError, np.linalg.LinAlgError)


def warm_reducer(dataset: Dataset, reducer: str, params: SweepParams, cache_dir: Path) -> str:
    """Fit (and cache) every fit of an expensive reducer the cells will ask for, so that cells sharing it
    need not each fit it; returns ``reducer``."""
    train = dataset.subset(dataset.train_mask)
    row_sets = [tr for tr, _ in _training_folds(train, params)] + [np.arange(train.X.shape[0])]
    if params.loco:
        row_sets += [tr for _, tr, _ in leave_one_group_out(train.course)]
    with single_thread():
        for rows in row_sets:
            fit_reducer(reducer, train.X[rows], n_scan=train.n_scan, seed=params.seed, cache_dir=cache_dir)
    return reducer


def cell_record(dataset: Dataset, reducer: str, model: str, *, params: SweepParams, key: str, cache_dir: Path,
                pred_path: Path) -> dict[str, Any]:
    """Evaluate one cell (one thread) into its record for the sweep; failures become an error record, so one
    bad cell cannot stop the others."""
    t0 = time.perf_counter()
    doc: dict[str, Any] = {"cell": cell_name(reducer, model), "reducer": reducer, "model": model, "key": key}
    try:
        with single_thread():
            doc.update(evaluate_cell(dataset, reducer, model, params, cache_dir, pred_path=pred_path))
        doc["status"] = "ok"
    except _CELL_ERRORS as err:
        line = err.line() if isinstance(err, LadpipeError) else f"{type(err).__name__}: {err}"
        doc.update({"status": "error", "error": line, "seconds": {"total": time.perf_counter() - t0}})
    return doc
