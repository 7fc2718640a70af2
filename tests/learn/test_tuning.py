"""Equal-budget tuning: counted work bounds decide results; the time caps count CPU seconds of the tuning thread
(so waiting on a loaded machine is free), and a binding cap is detected from the record."""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
import pytest
from sklearn.base import BaseEstimator
from sklearn.linear_model import Ridge

from ladpipe.learn import models as models_module
from ladpipe.learn.models import ModelSpec
from ladpipe.learn.space import Float
from ladpipe.learn.tuning import TRIAL_TIME_CAP, FoldData, time_cap_bound, tune


class _Waits(Ridge):  # type: ignore[misc]
    """Ridge that first waits (sleep: wall time, no CPU) or spins (CPU) for ``pause`` seconds."""

    def __init__(self, alpha: float = 1.0, pause: float = 0.0, spin: bool = False) -> None:
        super().__init__(alpha=alpha)
        self.pause = pause
        self.spin = spin

    def fit(self, X: Any, y: Any, sample_weight: Any = None) -> _Waits:
        if self.spin:
            end = time.thread_time() + self.pause
            while time.thread_time() < end:
                pass
        else:
            time.sleep(self.pause)
        super().fit(X, y, sample_weight=sample_weight)
        return self


def _folds() -> list[FoldData]:
    rng = np.random.default_rng(0)
    X = rng.standard_normal((60, 3))
    y = X @ np.array([1.0, -2.0, 0.5]) + 0.1 * rng.standard_normal(60)
    return [FoldData(X[:40], y[:40], np.ones(40), X[40:], y[40:]),
            FoldData(X[20:], y[20:], np.ones(40), X[:20], y[:20])]


@pytest.mark.parametrize(("spin", "expect_all"), [(False, True), (True, False)])
def test_budget_counts_cpu_not_waiting(monkeypatch: pytest.MonkeyPatch, spin: bool, expect_all: bool) -> None:
    def factory(p: Mapping[str, Any], seed: int) -> BaseEstimator:
        return _Waits(alpha=p.get("alpha", 1.0), pause=0.05, spin=spin)

    spec = ModelSpec("Waits", factory, {"alpha": Float(1e-3, 10.0, log=True)})
    monkeypatch.setitem(models_module.MODELS, "Waits", spec)
    # 6 trials x 2 folds x 0.05 s = 0.6 s of waiting or spinning against a 0.25 s budget
    result = tune("Waits", _folds(), trials=6, seconds=0.25, trial_seconds=10.0, startup_trials=6, seed=0)
    assert (result.trials_run == 6) is expect_all
    if not expect_all:
        assert 2 <= result.trials_run <= 4 and result.seconds_used >= 0.25


class _Counts(Ridge):  # type: ignore[misc]
    """Ridge that records the ``work`` setting of every fit (the class attribute ``seen``)."""

    seen: ClassVar[list[int]] = []

    def __init__(self, alpha: float = 1.0, work: int = 0) -> None:
        super().__init__(alpha=alpha)
        self.work = work

    def fit(self, X: Any, y: Any, sample_weight: Any = None) -> _Counts:
        self.seen.append(self.work)
        super().fit(X, y, sample_weight=sample_weight)
        return self


def test_tuning_work_bound_reaches_every_trial_fit_but_not_the_point(monkeypatch: pytest.MonkeyPatch) -> None:
    def factory(p: Mapping[str, Any], seed: int) -> BaseEstimator:
        return _Counts(alpha=p.get("alpha", 1.0), work=p.get("work", 999))

    spec = ModelSpec("Counts", factory, {"alpha": Float(1e-3, 10.0, log=True)}, tune_fixed={"work": 7})
    monkeypatch.setitem(models_module.MODELS, "Counts", spec)
    _Counts.seen = []
    result = tune("Counts", _folds(), trials=4, seconds=60.0, trial_seconds=60.0, startup_trials=4, seed=0)
    assert _Counts.seen and set(_Counts.seen) == {7}  # each of the 4 x 2 fold fits, bounded by the count
    assert "work" not in result.params and "alpha" in result.params  # the final fit gets its own default
    assert not result.time_capped


def test_each_slow_model_bounds_its_tuning_work_by_a_count() -> None:
    from ladpipe.learn.models import FOREST_TREES, MODELS, TUNE_FOREST_TREES, TUNE_SVR_MAX_ITER, make_model

    for name in ("SVR-Gauss", "SVR-Poly"):
        assert MODELS[name].tune_fixed == {"max_iter": TUNE_SVR_MAX_ITER}
        assert make_model(name, dict(MODELS[name].tune_fixed), 0).get_params()["max_iter"] == TUNE_SVR_MAX_ITER
        assert make_model(name, {}, 0).get_params()["max_iter"] > TUNE_SVR_MAX_ITER  # the final fit may go on
    forest = MODELS["RandomForest"]
    assert "n_estimators" not in forest.space and forest.tune_fixed == {"n_estimators": TUNE_FOREST_TREES}
    assert make_model("RandomForest", {}, 0).get_params()["n_estimators"] == FOREST_TREES


def test_same_folds_and_budget_give_the_same_search() -> None:
    a = tune("Ridge", _folds(), trials=6, seconds=60.0, trial_seconds=60.0, startup_trials=3, seed=1)
    b = tune("Ridge", _folds(), trials=6, seconds=60.0, trial_seconds=60.0, startup_trials=3, seed=1)
    assert (a.params, a.cv_rmse, a.trials_run) == (b.params, b.cv_rmse, b.trials_run) == (a.params, a.cv_rmse, 6)
    assert [h["state"] for h in a.history] == [h["state"] for h in b.history] and not a.time_capped


def _record(**kw: Any) -> dict[str, Any]:
    doc: dict[str, Any] = {"method": "optuna", "trials_given": 12, "trials_run": 12, "seconds_given": 90.0,
                           "seconds_used": 30.0, "history": [{"state": "complete"}, {"state": "pruned"}]}
    doc.update(kw)
    return doc


@pytest.mark.parametrize(("record", "bound"), [
    (_record(), False),
    (_record(history=[{"state": "complete"}, {"state": TRIAL_TIME_CAP}]), True),   # the per-trial cap stopped one
    (_record(trials_run=5, seconds_used=91.0), True),                              # the cell cap ended the search
    (_record(trials_run=12, seconds_used=91.0), False),                            # ... after the last trial: no effect
    (_record(trials_run=5, seconds_used=10.0), False),                             # stopped otherwise, not by time
    (_record(method="marginal-likelihood", trials_run=1, seconds_used=200.0), False),  # GP: a work cap, no clock
    ({}, False),
])
def test_time_cap_bound_reads_a_tuning_record(record: dict[str, Any], bound: bool) -> None:
    assert time_cap_bound(record) is bound


def test_a_binding_trial_cap_is_recorded(monkeypatch: pytest.MonkeyPatch) -> None:
    def factory(p: Mapping[str, Any], seed: int) -> BaseEstimator:
        return _Waits(alpha=p.get("alpha", 1.0), pause=0.05, spin=True)

    monkeypatch.setitem(models_module.MODELS, "Spins", ModelSpec("Spins", factory, {"alpha": Float(0.1, 1.0)}))
    result = tune("Spins", _folds(), trials=2, seconds=60.0, trial_seconds=0.01, startup_trials=2, seed=0)
    assert result.trials_run == 2 and result.time_capped
    assert all(h["state"] == TRIAL_TIME_CAP for h in result.history)


@pytest.mark.parametrize("model", ["SVR-Gauss", "SVR-Poly"])
def test_kernel_svr_folds_match_libsvm_kernels(monkeypatch: pytest.MonkeyPatch, model: str) -> None:
    """The tuning fits' kernel from the fold's inner products gives libsvm's own kernel's CV RMSE."""
    from dataclasses import replace

    from ladpipe.learn.tuning import cross_validate

    rng = np.random.default_rng(1)
    X = rng.standard_normal((160, 6))
    y = np.sin(X[:, 0]) + 0.3 * X[:, 1] ** 2 + 0.05 * rng.standard_normal(160)
    w = rng.choice([1.0, 2.0], 160)
    folds = [FoldData(X[:100], y[:100], w[:100], X[100:], y[100:]),
             FoldData(X[60:], y[60:], w[60:], X[:60], y[:60])]
    for point in ({"C": 3.0, "epsilon": 0.01, "gamma": 0.2, "degree": 3, "coef0": 0.5},
                  {"C": 0.1, "epsilon": 0.1, "gamma": 0.02, "degree": 2, "coef0": 1.0}):
        fast = cross_validate(model, point, folds, seed=0)
        spec = models_module.MODELS[model]
        assert spec.kernel_svr
        monkeypatch.setitem(models_module.MODELS, model, replace(spec, kernel_svr=False))
        native = cross_validate(model, point, folds, seed=0)
        monkeypatch.setitem(models_module.MODELS, model, spec)
        assert fast == pytest.approx(native, rel=1e-6)
