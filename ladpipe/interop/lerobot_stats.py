"""LeRobot's feature statistics, computed as lerobot 0.4.4's ``lerobot.datasets.compute_stats`` computes them, so a
policy normalised with an exported dataset's ``meta/stats.json`` sees the numbers LeRobot's own writer would
have recorded for the same frames.

Per episode and feature dimension: ``min``, ``max``, ``mean``, ``std`` (population), ``count`` and the quantiles
``q01 q10 q50 q90 q99``. LeRobot estimates the quantiles from a histogram of 5000 equal bins spanning the
episode's extremes (each widened by ``1e-10`` in the values' own dtype), interpolating linearly inside the bin
where the cumulative count reaches ``q * n``; an episode of a single frame has every quantile equal to its
mean. Dataset statistics aggregate the episodes' as ``aggregate_stats`` does: extremes of extremes,
count-weighted means, the pooled variance, and each quantile the count-weighted mean of the episodes' quantiles
(not the quantile of the pooled frames). The one difference: LeRobot accumulates ``mean`` and ``std`` in the
feature's dtype (float32 for vectors) as ``sqrt(E[x^2] - E[x]^2)``, which loses a column's std where it is far
below the column's mean; here they are float64 moments of the same values (the mean agrees with LeRobot's to
float32 rounding). An episode's extremes, count and quantiles are LeRobot's to the bit; aggregated ones agree to
float rounding (LeRobot folds the episodes in one at a time, here they are summed at once).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["BINS", "QUANTILES", "aggregate_stats", "episode_stats", "feature_stats", "stats_json"]

#: The quantiles LeRobot keeps (``compute_stats.DEFAULT_QUANTILES``) and its histogram's bin count.
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
BINS = 5000
#: How far LeRobot widens each histogram beyond the data's extremes.
_WIDEN = 1e-10

Stats = dict[str, npt.NDArray[Any]]


def _key(q: float) -> str:
    return f"q{int(q * 100):02d}"  # LeRobot's own naming: int(), not round()


def feature_stats(values: npt.NDArray[Any]) -> Stats:
    """One episode's statistics of one feature: ``values`` is ``(frames,)`` or ``(frames, dims)`` in the dtype
    LeRobot's writer holds it in (float32 vectors, int64 indices, float64 timestamps); each statistic has one
    entry per dimension, ``count`` is ``[frames]``. Extremes keep the values' dtype, as LeRobot's do."""
    batch = np.asarray(values).reshape(len(values), -1)
    moments = batch.astype(np.float64)
    stats: Stats = {"min": batch.min(0), "max": batch.max(0), "mean": moments.mean(0), "std": moments.std(0)}
    if len(batch) < 2:
        stats |= {_key(q): stats["mean"].copy() for q in QUANTILES}
    else:
        stats |= dict(zip(map(_key, QUANTILES), _histogram_quantiles(batch), strict=True))
    return stats | {"count": np.array([len(batch)])}


def _histogram_quantiles(batch: npt.NDArray[Any]) -> npt.NDArray[np.float64]:
    """``(len(QUANTILES), dims)``: LeRobot's ``RunningQuantileStats`` estimate from one batch, column by column."""
    lo, hi = batch.min(0), batch.max(0)
    out = np.empty((len(QUANTILES), batch.shape[1]))
    for i in range(batch.shape[1]):
        edges = np.linspace(lo[i] - _WIDEN, hi[i] + _WIDEN, BINS + 1)  # in the values' dtype, as LeRobot's
        cumulative = np.cumsum(np.histogram(batch[:, i], bins=edges)[0].astype(np.float64))
        for j, q in enumerate(QUANTILES):
            out[j, i] = _interpolate(cumulative, edges, q * len(batch))
    return out


def _interpolate(cumulative: npt.NDArray[np.float64], edges: npt.NDArray[Any], target: float) -> float:
    """LeRobot's ``_compute_single_quantile``: the first bin whose cumulative count reaches ``target``, entered
    linearly by the share of its count still needed (the lowest edge where the first bin already reaches it).
    The share is a float64 scalar, as LeRobot's is, so the step from a float32 edge is not rounded to float32."""
    idx = int(np.searchsorted(cumulative, target))
    if idx == 0:
        return float(edges[0])
    if idx >= len(cumulative):
        return float(edges[-1])
    before = cumulative[idx - 1]
    inside = cumulative[idx] - before
    if inside == 0:
        return float(edges[idx])
    share: np.float64 = (target - before) / inside
    return float(edges[idx] + share * (edges[idx + 1] - edges[idx]))


def episode_stats(columns: Mapping[str, npt.NDArray[Any]]) -> dict[str, Stats]:
    """Every feature's :func:`feature_stats` over one episode's frames (``columns``: feature name -> values)."""
    return {name: feature_stats(values) for name, values in columns.items() if len(values)}


def aggregate_stats(episodes: Sequence[Mapping[str, Stats]]) -> dict[str, Stats]:
    """Several episodes' statistics as one set, as LeRobot's ``aggregate_stats`` folds them: extremes of the
    extremes, count-weighted mean, pooled variance (each episode's variance plus its mean's squared offset),
    count-weighted quantiles."""
    out: dict[str, Stats] = {}
    for name in dict.fromkeys(k for ep in episodes for k in ep):
        parts = [ep[name] for ep in episodes if name in ep]
        counts = np.array([float(p["count"][0]) for p in parts])[:, None]
        total = counts.sum()
        means = np.stack([p["mean"] for p in parts])
        mean = (means * counts).sum(0) / total
        variance = ((np.stack([p["std"] for p in parts]) ** 2 + (means - mean) ** 2) * counts).sum(0) / total
        stat: Stats = {
            "min": np.stack([p["min"] for p in parts]).min(0),
            "max": np.stack([p["max"] for p in parts]).max(0),
            "mean": mean,
            "std": np.sqrt(variance),
            "count": np.array([int(total)]),
        }
        stat |= {_key(q): (np.stack([p[_key(q)] for p in parts]) * counts).sum(0) / total for q in QUANTILES}
        out[name] = stat
    return out


def stats_json(stats: Mapping[str, Stats]) -> dict[str, dict[str, list[Any]]]:
    """Statistics as ``meta/stats.json`` and the episode table hold them: plain lists per statistic."""
    return {name: {k: np.asarray(v).tolist() for k, v in stat.items()} for name, stat in stats.items()}
