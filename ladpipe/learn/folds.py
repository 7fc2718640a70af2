"""Cross-validation folds over training samples that respect the time series.

``block`` (the default): each session's samples, in time order, are cut into ``k`` contiguous blocks and fold ``i``
validates on block ``i`` of every session; ``gap`` samples either side of a validation block are left out of
training, so 4 Hz autocorrelation cannot leak across the boundary. ``random``: shuffled K-fold, the 2019 paper's
protocol, available for parity (it flatters every model). ``leave_one_group_out`` builds the leave-one-course-out
splits.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt

from ladpipe.arrays import I64

__all__ = ["FOLD_KINDS", "Fold", "block_folds", "leave_one_group_out", "make_folds", "random_folds"]

Fold = tuple[I64, I64]  # (train indices, validation indices) into the rows given
FoldKind = Literal["block", "random"]
FOLD_KINDS: tuple[str, ...] = ("block", "random")


def block_folds(session: npt.NDArray[np.str_], t_ns: npt.NDArray[np.int64], k: int = 5, gap: int = 0) -> list[Fold]:
    """Contiguous time blocks per session; fold ``i`` validates on block ``i`` of each session."""
    if k < 2:
        raise ValueError(f"need at least 2 folds, got {k}")
    n = session.shape[0]
    fold_of = np.full(n, -1, dtype=np.int64)
    drop = np.zeros((k, n), dtype=bool)
    for s in np.unique(session):
        rows = np.flatnonzero(session == s)
        rows = rows[np.argsort(t_ns[rows], kind="stable")]
        bounds = np.linspace(0, rows.size, k + 1).round().astype(np.int64)
        for i in range(k):
            lo, hi = bounds[i], bounds[i + 1]
            fold_of[rows[lo:hi]] = i
            if gap:
                drop[i, rows[max(0, lo - gap):lo]] = True
                drop[i, rows[hi:hi + gap]] = True
    folds: list[Fold] = []
    for i in range(k):
        val = np.flatnonzero(fold_of == i)
        train = np.flatnonzero((fold_of != i) & ~drop[i])
        if val.size and train.size:
            folds.append((train, val))
    return folds


def random_folds(n: int, k: int = 5, seed: int = 0) -> list[Fold]:
    """Shuffled K-fold (what the paper did)."""
    if k < 2:
        raise ValueError(f"need at least 2 folds, got {k}")
    perm = np.random.default_rng(seed).permutation(n)
    parts = np.array_split(perm, k)
    return [(np.sort(np.concatenate(parts[:i] + parts[i + 1:])).astype(np.int64), np.sort(p).astype(np.int64))
            for i, p in enumerate(parts) if p.size]


def make_folds(kind: str, session: npt.NDArray[np.str_], t_ns: npt.NDArray[np.int64], *, k: int, gap: int,
               seed: int) -> list[Fold]:
    """Folds of ``kind`` (``block`` or ``random``)."""
    if kind == "block":
        return block_folds(session, t_ns, k=k, gap=gap)
    if kind == "random":
        return random_folds(session.shape[0], k=k, seed=seed)
    raise ValueError(f"unknown fold kind {kind!r} (known: {', '.join(FOLD_KINDS)})")


def leave_one_group_out(groups: npt.NDArray[np.str_]) -> list[tuple[str, I64, I64]]:
    """One ``(group, train, test)`` per group value, when there are at least two groups."""
    values = [str(v) for v in np.unique(groups)]
    if len(values) < 2:
        return []
    return [(v, np.flatnonzero(groups != v).astype(np.int64), np.flatnonzero(groups == v).astype(np.int64))
            for v in values]
