"""Scan reducers: scikit-learn transformers over the leading ``n_scan`` columns (the scan bins).

Every reducer maps ``X = [scan (n_scan columns) | scalars]`` to ``[reduced scan | scalars]``: the scalar features
(gaze, joystick) pass through unchanged. ``n_scan=None`` treats every column as scan. Fitted state is plain numpy
(``indices_``, ``components_``, ``mean_``) so an exported policy can apply it without scikit-learn:

- :class:`FullScan`, :class:`SubSample`, :class:`NoScan`: ``X[:, indices_]`` then the scalars.
- :class:`ScanPCA`: ``(X[:, :n_scan_] - mean_) @ components_.T`` then the scalars.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from sklearn.base import BaseEstimator, TransformerMixin
from sklearn.utils.validation import check_is_fitted, validate_data

from ladpipe.arrays import F64

__all__ = ["FullScan", "NoScan", "ScanPCA", "ScanReducer", "SubSample", "split_scan"]


def split_scan(X: F64, n_scan: int) -> tuple[F64, F64]:
    """The scan block and the scalar block of ``X``."""
    return X[:, :n_scan], X[:, n_scan:]


class ScanReducer(TransformerMixin, BaseEstimator):  # type: ignore[misc]
    """Base class: validates input, resolves ``n_scan_`` and glues the reduced scan to the scalars."""

    def __init__(self, n_scan: int | None = None) -> None:
        self.n_scan = n_scan

    def _resolve_n_scan(self, n_features: int) -> int:
        if self.n_scan is None:
            return n_features
        if self.n_scan < 0:
            raise ValueError(f"n_scan must be >= 0, got {self.n_scan}")
        return min(self.n_scan, n_features)

    def fit(self, X: npt.ArrayLike, y: object = None) -> ScanReducer:
        """Learn the reduction from the scan columns of ``X`` (``y`` is ignored: reducers are unsupervised)."""
        Xv = validate_data(self, X, dtype=np.float64)
        self.n_scan_ = self._resolve_n_scan(Xv.shape[1])
        self._fit_scan(Xv[:, : self.n_scan_])
        return self

    def transform(self, X: npt.ArrayLike) -> F64:
        """Reduced scan columns followed by the untouched scalar columns."""
        check_is_fitted(self, "n_scan_")
        Xv = validate_data(self, X, dtype=np.float64, reset=False)
        scan, rest = split_scan(Xv, self.n_scan_)
        return np.hstack([self._reduce_scan(scan), rest])

    def _fit_scan(self, scan: F64) -> None:
        raise NotImplementedError

    def _reduce_scan(self, scan: F64) -> F64:
        raise NotImplementedError


class _IndexReducer(ScanReducer):
    """Keeps the scan bins listed in ``indices_``."""

    def _reduce_scan(self, scan: F64) -> F64:
        return np.asarray(scan[:, self.indices_], dtype=np.float64)


class FullScan(_IndexReducer):
    """Keeps every scan bin (the identity)."""

    def _fit_scan(self, scan: F64) -> None:
        self.indices_ = np.arange(scan.shape[1], dtype=np.int64)


class NoScan(_IndexReducer):
    """Drops the scan: only the scalar features remain."""

    def _fit_scan(self, scan: F64) -> None:
        self.indices_ = np.zeros(0, dtype=np.int64)


class SubSample(_IndexReducer):
    """Keeps ``n_bins`` bins at uniform angular spacing around the circular scan (all of them if fewer)."""

    def __init__(self, n_bins: int = 16, n_scan: int | None = None) -> None:
        super().__init__(n_scan=n_scan)
        self.n_bins = n_bins

    def _fit_scan(self, scan: F64) -> None:
        if self.n_bins < 1:
            raise ValueError(f"n_bins must be >= 1, got {self.n_bins}")
        n = scan.shape[1]
        k = min(self.n_bins, n)
        self.indices_ = np.unique(np.floor(np.arange(k) * (n / k)).astype(np.int64)) if k else np.zeros(0, np.int64)


class ScanPCA(ScanReducer):
    """Principal components of the scan, as many as explain ``variance`` of it (a share in (0, 1])."""

    def __init__(self, variance: float = 0.9, n_scan: int | None = None) -> None:
        super().__init__(n_scan=n_scan)
        self.variance = variance

    def _fit_scan(self, scan: F64) -> None:
        if not 0.0 < self.variance <= 1.0:
            raise ValueError(f"variance must lie in (0, 1], got {self.variance}")
        self.mean_ = scan.mean(axis=0) if scan.shape[1] else np.zeros(0)
        if scan.shape[1] == 0:
            self.components_ = np.zeros((0, 0))
            self.explained_variance_ratio_ = np.zeros(0)
            return
        centred = scan - self.mean_
        _, s, vt = np.linalg.svd(centred, full_matrices=False)
        # Deterministic sign: the largest-magnitude loading of each component is positive.
        signs = np.sign(vt[np.arange(vt.shape[0]), np.argmax(np.abs(vt), axis=1)])
        signs[signs == 0] = 1.0
        vt = vt * signs[:, None]
        var = s**2
        total = var.sum()
        ratio = var / total if total > 0 else np.zeros_like(var)
        k = int(np.searchsorted(np.cumsum(ratio), self.variance - 1e-12) + 1) if total > 0 else 1
        k = max(1, min(k, vt.shape[0]))
        self.components_ = np.ascontiguousarray(vt[:k])
        self.explained_variance_ratio_ = ratio[:k]

    def _reduce_scan(self, scan: F64) -> F64:
        return np.asarray((scan - self.mean_) @ self.components_.T, dtype=np.float64)
