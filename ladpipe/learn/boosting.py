"""Histogram gradient boosting whose bins come from unweighted quantiles, so sample weights stay cheap.

scikit-learn 1.9's ``HistGradientBoostingRegressor`` computes *weighted* bin thresholds when ``sample_weight`` is
given, one ``_weighted_percentile`` call per bin and feature: measured here, 25 s for 1,500 x 363 against 0.3 s
unweighted. This wrapper bins each feature at its unweighted quantiles itself (``thresholds_``, plain numpy), hands
the integer codes to the booster (which then takes its fast path: no more distinct values than bins) and weights
only the gradients, which is where sample weights matter. After fitting, every split is mapped back from codes
to feature values, so ``booster_`` is a plain fitted ``HistGradientBoostingRegressor`` on raw ``X`` (the cell's
Pipeline holds it directly; see ``ladpipe.learn.cell.fit_pipeline``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.ensemble import HistGradientBoostingRegressor
from sklearn.utils.validation import _check_sample_weight, check_is_fitted, validate_data

__all__ = ["BinnedGradientBoosting"]


class BinnedGradientBoosting(RegressorMixin, BaseEstimator):  # type: ignore[misc]
    """Shallow-tree gradient boosting (squared error) on per-feature quantile bins; honours ``sample_weight``."""

    def __init__(self, max_iter: int = 100, *, learning_rate: float = 0.1, min_samples_leaf: int = 20,
                 max_depth: int = 3, max_bins: int = 64, random_state: int | None = 0) -> None:
        self.max_iter = max_iter
        self.learning_rate = learning_rate
        self.min_samples_leaf = min_samples_leaf
        self.max_depth = max_depth
        self.max_bins = max_bins
        self.random_state = random_state

    def _codes(self, X: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        out = np.empty_like(X)
        for j, thr in enumerate(self.thresholds_):
            out[:, j] = np.searchsorted(thr, X[:, j], side="left")
        return out

    def fit(self, X: npt.ArrayLike, y: npt.ArrayLike, sample_weight: npt.ArrayLike | None = None
            ) -> BinnedGradientBoosting:
        """Bin every feature at its quantiles, then boost on the codes with the weights."""
        Xv, yv = validate_data(self, X, y, dtype=np.float64, y_numeric=True)
        w = _check_sample_weight(sample_weight, Xv, dtype=np.float64)
        if not 2 <= self.max_bins <= 255:
            raise ValueError(f"max_bins must lie in [2, 255], got {self.max_bins}")
        q = np.linspace(0, 1, self.max_bins + 1)[1:-1]
        self.thresholds_ = []
        for j in range(Xv.shape[1]):
            distinct = np.unique(Xv[:, j])
            if distinct.size <= self.max_bins:
                thr = (distinct[:-1] + distinct[1:]) / 2
            else:
                thr = np.unique(np.quantile(Xv[:, j], q, method="averaged_inverted_cdf"))
            self.thresholds_.append(np.asarray(thr, dtype=np.float64))
        self.booster_ = HistGradientBoostingRegressor(
            loss="squared_error", max_iter=self.max_iter, learning_rate=self.learning_rate,
            min_samples_leaf=self.min_samples_leaf, max_depth=self.max_depth, max_bins=self.max_bins,
            early_stopping=False, random_state=self.random_state,
        ).fit(self._codes(Xv), yv, sample_weight=w)
        self._to_raw_thresholds()
        self.n_iter_ = self.booster_.n_iter_
        return self

    def _to_raw_thresholds(self) -> None:
        """Rewrite every split from code space to feature space, so ``booster_`` predicts on raw ``X``.

        A split sends ``code <= t`` left; ``code(x) <= k`` holds exactly when ``x <= thresholds_[j][k]``.
        """
        for iteration in self.booster_._predictors:
            for predictor in iteration:
                nodes = predictor.nodes
                for i in np.flatnonzero(nodes["is_leaf"] == 0):
                    thr = self.thresholds_[int(nodes["feature_idx"][i])]
                    k = int(np.floor(nodes["num_threshold"][i]))
                    nodes["num_threshold"][i] = thr[k] if k < thr.size else np.inf

    def predict(self, X: npt.ArrayLike) -> Any:
        """Predictions for the rows of ``X`` (``booster_`` splits on raw feature values)."""
        check_is_fitted(self, "booster_")
        Xv = validate_data(self, X, dtype=np.float64, reset=False)
        return self.booster_.predict(Xv)
