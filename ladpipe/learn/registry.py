"""The reducer registry: every scan reduction of the sweep by name (the 2019 paper's Table I rows).

``REDUCERS[name](n_scan, seed)`` builds an unfitted reducer. ``EXPENSIVE`` names the reducers whose fits the sweep
caches on disk (the autoencoders); the others refit in milliseconds.
"""

from __future__ import annotations

from collections.abc import Callable

from ladpipe.learn.autoencoder import Autoencoder
from ladpipe.learn.reducers import FullScan, NoScan, ScanPCA, ScanReducer, SubSample

__all__ = ["EXPENSIVE", "REDUCERS", "ReducerFactory", "make_reducer"]

ReducerFactory = Callable[[int, int], ScanReducer]

#: Encoder hidden layers per code size: at most four fully connected layers (encoder + decoder) in all.
_AE_HIDDEN: dict[int, tuple[int, ...]] = {256: (), 64: (), 16: (64,), 4: (64,)}


def _subsamp(k: int) -> ReducerFactory:
    return lambda n_scan, seed: SubSample(n_bins=k, n_scan=n_scan)


def _pca(share: float) -> ReducerFactory:
    return lambda n_scan, seed: ScanPCA(variance=share, n_scan=n_scan)


def _ae(k: int) -> ReducerFactory:
    return lambda n_scan, seed: Autoencoder(n_components=k, hidden=_AE_HIDDEN[k], n_scan=n_scan, random_state=seed)


REDUCERS: dict[str, ReducerFactory] = {
    "FullScan": lambda n_scan, seed: FullScan(n_scan=n_scan),
    **{f"SubSamp{k}": _subsamp(k) for k in (256, 64, 16, 4)},
    "NoScan": lambda n_scan, seed: NoScan(n_scan=n_scan),
    **{f"PCA{p}": _pca(p / 100) for p in (99, 90, 75, 50)},
    **{f"Autoenc{k}": _ae(k) for k in (256, 64, 16, 4)},
}

EXPENSIVE: frozenset[str] = frozenset(f"Autoenc{k}" for k in (256, 64, 16, 4))


def make_reducer(name: str, n_scan: int, seed: int) -> ScanReducer:
    """An unfitted reducer ``name`` over the first ``n_scan`` columns."""
    return REDUCERS[name](n_scan, seed)
