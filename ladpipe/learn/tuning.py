"""Equal-budget hyper-parameter tuning: seeded Optuna TPE over a model's declared space, scored by fold RMSE.

Every model gets the same ``trials`` and ``seconds``. A trial fits the model fold by fold on pre-reduced, pre-scaled
features (training rows subsampled to ``tune_max_train``, validation rows whole) and reports the pooled RMSE so
far after each fold, so the median pruner stops hopeless trials early; a trial that passes ``trial_seconds`` is
stopped too. Models tuned by the marginal likelihood (GPs) or with nothing to tune get one cross-validated trial.

The budget that decides a result is a count: ``trials``, and each tuning fit's work bound (the model's
``ModelSpec.tune_fixed``: libsvm iterations, forest trees). The time caps are safety nets sized not to bind on
the default grid. They are CPU seconds of the tuning thread (:data:`clock`), not wall time, so a loaded machine
does not shrink them, but CPU time still varies a little from run to run: a result is reproducible exactly when
no time cap bound, which :func:`time_cap_bound` reads back from a cell's tuning record.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from ladpipe.arrays import F64
from ladpipe.learn.models import MODELS, make_model
from ladpipe.learn.space import sample

__all__ = ["TRIAL_TIME_CAP", "FoldData", "TuneResult", "cross_validate", "time_cap_bound", "tune"]


@dataclass(frozen=True)
class FoldData:
    """One fold's model inputs, already reduced and scaled with parts fitted on the fold's training rows."""

    Z_train: F64
    y_train: F64
    w_train: F64
    Z_val: F64
    y_val: F64

    @cached_property
    def gram(self) -> tuple[F64, F64, F64, F64]:
        """Inner products ``Z_train Z_train^T``, ``Z_val Z_train^T`` and both row sets' squared norms, computed once
        per fold: every trial of a kernel SVR builds its kernel from them (:func:`_kernel_svr`)."""
        return (self.Z_train @ self.Z_train.T, self.Z_val @ self.Z_train.T,
                np.einsum("ij,ij->i", self.Z_train, self.Z_train), np.einsum("ij,ij->i", self.Z_val, self.Z_val))


@dataclass
class TuneResult:
    """The chosen point and what the search cost."""

    params: dict[str, Any]
    cv_rmse: float
    trials_given: int
    trials_run: int
    trials_complete: int
    trials_pruned: int  # stopped by the median pruner, the per-trial time cap, or a numerical failure
    seconds_given: float
    seconds_used: float
    history: list[dict[str, Any]] = field(default_factory=list)

    @property
    def time_capped(self) -> bool:
        """Whether a time cap (per trial or per cell) changed the search: then the result depends on timing."""
        return time_cap_bound({"method": "optuna", "trials_given": self.trials_given,
                               "trials_run": self.trials_run, "seconds_given": self.seconds_given,
                               "seconds_used": self.seconds_used, "history": self.history})


#: The budget clock: CPU seconds of the calling thread (the models run single-threaded in it).
clock = time.thread_time


#: The history state of a trial stopped by the per-trial time cap.
TRIAL_TIME_CAP = "trial time cap"


def time_cap_bound(tuning: Mapping[str, Any]) -> bool:
    """Whether a time cap bound in a cell's tuning record (``TuneResult`` fields, or the cell JSON's ``tuning``).

    The per-trial cap bound when a trial stopped on it; the per-cell cap bound when it stopped the search before
    its trials ran out. A single-fit "tuning" (marginal likelihood, nothing to tune) has no time cap.
    """
    if tuning.get("method", "optuna") != "optuna":
        return False
    if any(isinstance(h, Mapping) and h.get("state") == TRIAL_TIME_CAP for h in tuning.get("history") or []):
        return True
    values = [tuning.get(k) for k in ("trials_run", "trials_given", "seconds_used", "seconds_given")]
    numbers = [float(v) for v in values if isinstance(v, int | float)]
    if len(numbers) < len(values):
        return False
    run, given, used, cap = numbers
    return run < given and used >= cap


class _TrialStopError(Exception):
    """Raised inside a CV run to stop a trial early (pruned or out of time)."""


def _fit(est: Any, Z: F64, y: F64, w: F64) -> Any:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # convergence warnings: the iteration caps are deliberate
        return est.fit(Z, y if y.ndim == 1 or y.shape[1] > 1 else y[:, 0], sample_weight=w)


def _predict(est: Any, Z: F64, like: F64) -> F64:
    pred = np.asarray(est.predict(Z), dtype=np.float64)
    return pred.reshape(like.shape)


def _kernel_svr(est: Any, fold: FoldData) -> F64:
    """Fit a kernel SVR on the fold from its kernel matrix (``kernel="precomputed"``) and predict its validation
    rows: the same kernel values libsvm computes row by row (``x.x + y.y - 2 x.y`` for the RBF distance,
    ``gamma x.y + coef0`` for the polynomial), here from the fold's cached inner products, so a trial pays only
    the elementwise kernel and libsvm's iterations. Same support vectors and iterations as the native kernel; tuning
    CPU of four SVR cells 1.9x lower, 3.8x on the full scan (``benchmarks/bench_tuning.py``)."""
    G_tr, G_val, sq_tr, sq_val = fold.gram
    gamma = est.gamma
    if gamma == "scale":  # scikit-learn's rule, on the fold's training rows
        var = float(fold.Z_train.var())
        gamma = 1.0 / (fold.Z_train.shape[1] * var) if var > 0 else 1.0
    gamma = float(gamma)
    if est.kernel == "rbf":
        K_tr = np.exp(-gamma * (sq_tr[:, None] + sq_tr[None, :] - 2.0 * G_tr))
        K_val = np.exp(-gamma * (sq_val[:, None] + sq_tr[None, :] - 2.0 * G_val))
    else:
        K_tr = (gamma * G_tr + est.coef0) ** est.degree
        K_val = (gamma * G_val + est.coef0) ** est.degree
    est.set_params(kernel="precomputed")
    _fit(est, K_tr, fold.y_train, fold.w_train)
    return _predict(est, K_val, fold.y_val)


def cross_validate(model: str, params: Mapping[str, Any], folds: Sequence[FoldData], *, seed: int,
                   report: Any = None, deadline: float | None = None) -> float:
    """Pooled validation RMSE over ``folds``; ``report(step, rmse)`` may raise to stop early."""
    sq = 0.0
    count = 0
    for i, fold in enumerate(folds):
        n_targets = 1 if fold.y_train.ndim == 1 else fold.y_train.shape[1]
        est = make_model(model, params, seed, n_targets)
        if MODELS[model].kernel_svr and n_targets == 1:
            pred = _kernel_svr(est, fold)
        else:
            pred = _predict(_fit(est, fold.Z_train, fold.y_train, fold.w_train), fold.Z_val, fold.y_val)
        err = pred - fold.y_val
        sq += float(np.sum(err**2))
        count += err.size
        rmse = float(np.sqrt(sq / count))
        if not np.isfinite(rmse):
            raise _TrialStopError("non-finite predictions")
        if report is not None:
            report(i, rmse)
        if deadline is not None and i + 1 < len(folds) and clock() > deadline:
            raise _TrialStopError(TRIAL_TIME_CAP)
    return float(np.sqrt(sq / count))


def tune(model: str, folds: Sequence[FoldData], *, trials: int, seconds: float, trial_seconds: float,
         startup_trials: int, seed: int, fixed: Mapping[str, Any] | None = None) -> TuneResult:
    """Search ``model``'s space under the budget; return the best point and its CV RMSE.

    ``fixed`` settings (e.g. a GP's compute cap) go to every fit and are not part of the returned point; so do the
    model's own tuning work bounds (``ModelSpec.tune_fixed``), which ``fixed`` may override.
    """
    spec = MODELS[model]
    fixed = {**spec.tune_fixed, **(fixed or {})}
    t0 = clock()
    if spec.tuning != "optuna" or not spec.space:
        rmse = cross_validate(model, fixed, folds, seed=seed)
        used = clock() - t0
        return TuneResult({}, rmse, trials, 1, 1, 0, seconds, used, [{"params": {}, "rmse": rmse, "state": "complete"}])

    import optuna  # lazy: optuna's import is slow and only tuning needs it

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = optuna.samplers.TPESampler(seed=seed, n_startup_trials=startup_trials)
    pruner = optuna.pruners.MedianPruner(n_startup_trials=startup_trials, n_warmup_steps=0)
    study = optuna.create_study(direction="minimize", sampler=sampler, pruner=pruner)
    history: list[dict[str, Any]] = []

    def objective(trial: optuna.Trial) -> float:
        point = sample(trial, spec.space)
        started = clock()

        def report(step: int, rmse: float) -> None:
            trial.report(rmse, step)
            if trial.should_prune():
                raise _TrialStopError("pruned")

        try:
            rmse = cross_validate(model, {**fixed, **point}, folds, seed=seed, report=report,
                                  deadline=started + trial_seconds)
        except _TrialStopError as stop:
            history.append({"params": point, "state": str(stop), "seconds": clock() - started})
            raise optuna.TrialPruned(str(stop)) from None
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as err:
            history.append({"params": point, "state": f"failed: {err}", "seconds": clock() - started})
            raise optuna.TrialPruned(f"failed: {err}") from None
        history.append({"params": point, "rmse": rmse, "state": "complete", "seconds": clock() - started})
        return rmse

    def spent(study: optuna.Study, _trial: optuna.trial.FrozenTrial) -> None:
        if clock() - t0 >= seconds:
            study.stop()

    study.optimize(objective, n_trials=trials, callbacks=[spent], catch=())
    used = clock() - t0
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    pruned = sum(1 for t in study.trials if t.state == optuna.trial.TrialState.PRUNED)
    if complete:
        best = min(complete, key=lambda t: float(t.value if t.value is not None else np.inf))
        params, rmse = dict(best.params), float(best.value if best.value is not None else np.nan)
    else:  # nothing finished inside the budget: the best partial score (fewer folds), not a new fit
        partial = [t for t in study.trials if t.intermediate_values]
        if partial:
            best = min(partial, key=lambda t: t.intermediate_values[max(t.intermediate_values)])
            params, rmse = dict(best.params), float(best.intermediate_values[max(best.intermediate_values)])
        else:
            params, rmse = {}, cross_validate(model, fixed, folds, seed=seed)
    return TuneResult(params, rmse, trials, len(study.trials), len(complete), pruned, seconds, used, history)
