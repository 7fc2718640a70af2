"""Equal-budget tuning: the budget counts CPU seconds of the tuning thread, so waiting (a loaded machine) is free."""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np
import pytest
from sklearn.base import BaseEstimator
from sklearn.linear_model import Ridge

from ladpipe.learn import models as models_module
from ladpipe.learn.models import ModelSpec
from ladpipe.learn.space import Float
from ladpipe.learn.tuning import FoldData, tune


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
