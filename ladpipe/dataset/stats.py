"""Per-feature statistics (over the training split only, so nothing leaks from the test courses)."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["column_stats", "feature_stats"]


def column_stats(a: npt.NDArray[np.float64]) -> dict[str, list[float]]:
    """Mean, std, min, max, 1st and 99th percentile of each column of ``(n, d)`` ``a``."""
    if a.shape[0] == 0:
        nan = [float("nan")] * a.shape[1]
        return dict.fromkeys(("mean", "std", "min", "max", "q01", "q99"), nan)
    q01, q99 = np.percentile(a, [1.0, 99.0], axis=0)
    return {
        "mean": a.mean(axis=0).tolist(),
        "std": a.std(axis=0).tolist(),
        "min": a.min(axis=0).tolist(),
        "max": a.max(axis=0).tolist(),
        "q01": q01.tolist(),
        "q99": q99.tolist(),
    }


def feature_stats(
    X: npt.NDArray[np.float64],
    y: npt.NDArray[np.float64],
    n_scan: int,
    scalars: tuple[str, ...],
    targets: tuple[str, ...],
) -> dict[str, Any]:
    """``stats.json`` content: the scan block as per-bin arrays, every scalar and target as one number
    each."""
    out: dict[str, Any] = {"count": int(X.shape[0]), "features": {}, "target": {}}
    if n_scan:
        out["features"]["scan"] = column_stats(X[:, :n_scan])
    for i, name in enumerate(scalars):
        out["features"][name] = {k: v[0] for k, v in column_stats(X[:, n_scan + i : n_scan + i + 1]).items()}
    y2 = y.reshape(y.shape[0], -1)
    for i, name in enumerate(targets):
        out["target"][name] = {k: v[0] for k, v in column_stats(y2[:, i : i + 1]).items()}
    return out
