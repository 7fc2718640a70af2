"""Scores: RMSE overall and per group; block-bootstrap confidence intervals that respect autocorrelation."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ladpipe.arrays import F64

__all__ = ["block_bootstrap_ci", "grid_rate_hz", "relative_improvement", "rmse", "rmse_by"]


def rmse(y_true: F64, y_pred: F64) -> float:
    """Root mean squared error over every element (all targets pooled)."""
    err = np.asarray(y_pred, dtype=np.float64).reshape(np.shape(y_true)) - y_true
    return float(np.sqrt(np.mean(err**2))) if err.size else float("nan")


def rmse_by(y_true: F64, y_pred: F64, groups: npt.NDArray[np.str_]) -> dict[str, float]:
    """RMSE for each non-empty group value."""
    return {str(g): rmse(y_true[groups == g], y_pred[groups == g]) for g in np.unique(groups) if str(g)}


def grid_rate_hz(t_ns: npt.NDArray[np.int64], session: npt.NDArray[np.str_], default: float = 4.0) -> float:
    """The sample rate, from the median time step within sessions."""
    steps = [np.diff(np.sort(t_ns[session == s])) for s in np.unique(session)]
    flat = np.concatenate([s for s in steps if s.size]) if any(s.size for s in steps) else np.zeros(0)
    flat = flat[flat > 0]
    return float(1e9 / np.median(flat)) if flat.size else default


def block_bootstrap_ci(
    y_true: F64, y_pred: F64, session: npt.NDArray[np.str_], t_ns: npt.NDArray[np.int64],
    *, block: int, resamples: int, seed: int, level: float = 0.95,
) -> tuple[float, float]:
    """Percentile interval of the RMSE, resampling contiguous time blocks of ``block`` samples per session."""
    sq = (np.asarray(y_pred, dtype=np.float64).reshape(np.shape(y_true)) - y_true) ** 2
    sq = sq.reshape(sq.shape[0], -1).mean(axis=1)
    sums: list[float] = []
    counts: list[int] = []
    for s in np.unique(session):
        rows = np.flatnonzero(session == s)
        rows = rows[np.argsort(t_ns[rows], kind="stable")]
        for start in range(0, rows.size, max(1, block)):
            part = sq[rows[start:start + block]]
            sums.append(float(part.sum()))
            counts.append(part.size)
    if not sums or resamples < 1:
        return float("nan"), float("nan")
    s_arr, c_arr = np.asarray(sums), np.asarray(counts, dtype=np.float64)
    picks = np.random.default_rng(seed).integers(0, s_arr.size, size=(resamples, s_arr.size))
    stats = np.sqrt(s_arr[picks].sum(axis=1) / c_arr[picks].sum(axis=1))
    alpha = (1.0 - level) / 2
    lo, hi = np.quantile(stats, [alpha, 1.0 - alpha])
    return float(lo), float(hi)


def relative_improvement(value: float, reference: float) -> float:
    """``(reference - value) / reference``: positive when ``value`` is the lower (better) RMSE."""
    if not np.isfinite(value) or not np.isfinite(reference) or reference == 0:
        return float("nan")
    return float((reference - value) / reference)
