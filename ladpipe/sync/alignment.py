"""The demonstrator's reaction delay, estimated from the logs: the delay whose inputs best explain its commands.

For each candidate delay ``d`` (0 to ``alignment.max_ms`` in ``alignment.step_ms`` steps) the demonstrator's
command at each of its own message times ``a`` is explained from the inputs sampled causally as of ``a - d``
(the same rule sync and the chair use) by a ridge regression on a fixed nonlinear basis of those inputs: each
scalar feature with its positive part and tanh, and the merged inverted scan pooled into sectors with their
squares. Streams built from the target at the same instant (``target_derived``) are left out, or they would
explain it at ``d = 0``. The score is the block cross-validated RMSE (contiguous blocks, fitted on the others),
so the curve's minimum is the delay whose inputs predict best on data the fit has not seen; its uncertainty is
the spread of that minimum over a block bootstrap. Each row's out-of-fold error is also kept, under the basis
plus hinges of the scan sectors, for a delay that varies in time (:mod:`ladpipe.sync.varying`).

Sessions are pooled per demonstrator over the training sessions only (the test course only tests); each
session's own curve is kept for the report.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ladpipe.arrays import F64, I64
from ladpipe.runtime.sampling import latest_at_or_before

__all__ = ["DelayCurve", "DelayInputs", "DelayPath", "delay_curve", "path_curve", "pool_curves"]


#: Demonstrator commands used per second of recording by the per-candidate fits (every message at 50 Hz adds
#: little there but time).
EVAL_RATE_HZ = 20.0
#: ... and by the fits along a path (:func:`path_curve`), which must place the delay within a few ms where the
#: command turns fast: every message up to this rate (benchmarks/results/wandering_delay.md).
PATH_RATE_HZ = 50.0
#: Contiguous cross-validation blocks per session.
BLOCKS = 10
#: Ridge penalty relative to the number of rows (standardised basis).
RIDGE = 1e-3
#: Block-bootstrap resamples for the interval of the minimum.
BOOTSTRAP = 400
#: Where the per-row errors for a varying delay add hinges ``max(s - c, 0) ** 2`` of each sector's inverted
#: scan (1/m): locally the plain basis's misfit near obstacles can outweigh the delay's own signal.
HINGES = (0.5, 0.8)


@dataclass(frozen=True)
class DelayInputs:
    """One session's streams as the estimate needs them, all on one clock (ns).

    ``target_t``/``target``: the demonstrator's message times and values ``(m, k)``; ``scalars``: per feature
    column ``(times, values, max_age_ns)``; ``usable``: optional per-column validity of each sample (the gaze
    filter); ``sectors``: per scanner ``(times, pooled inverted scan (n, s), max_age_ns)``.
    """

    target_t: I64
    target: F64
    scalars: Mapping[str, tuple[I64, F64, int]]
    usable: Mapping[str, npt.NDArray[np.bool_]]
    sectors: Sequence[tuple[I64, F64, int]]


@dataclass(frozen=True)
class DelayPath:
    """A delay that varies in time: ``delay_ns`` at knot times ``knots_ns`` (the demonstrator's command times,
    log clock), linear between them and constant beyond."""

    knots_ns: I64
    delay_ns: F64

    def at(self, t_ns: I64) -> I64:
        """The delay (ns) at each of ``t_ns``."""
        out: I64 = np.rint(np.interp(t_ns, self.knots_ns, self.delay_ns)).astype(np.int64)
        return out


@dataclass(frozen=True)
class DelayCurve:
    """Cross-validated squared error per block (``(blocks, candidates)``) and rows per block; for one session
    also each evaluated row's time (ns) and out-of-fold squared error per candidate (``(rows, candidates)``),
    from which :mod:`ladpipe.sync.varying` follows a delay that changes in time."""

    delays_ms: F64
    sse: F64
    rows: F64
    row_t: I64 | None = None
    row_sq: F64 | None = None

    @property
    def rmse(self) -> F64:
        out: F64 = np.sqrt(self.sse.sum(axis=0) / max(float(self.rows.sum()), 1.0))
        return out

    def summary(self, seed: int = 0) -> dict[str, Any]:
        """Estimate (ms, refined between grid points), its 95 % block-bootstrap interval, and the curve."""
        best = _refined_min(self.delays_ms, self.rmse)
        rng = np.random.default_rng(seed)
        k = self.sse.shape[0]
        draws = []
        for _ in range(BOOTSTRAP if k > 1 else 0):
            pick = rng.integers(0, k, k)
            sse, n = self.sse[pick].sum(axis=0), max(float(self.rows[pick].sum()), 1.0)
            draws.append(_refined_min(self.delays_ms, np.sqrt(sse / n)))
        lo, hi = (np.percentile(draws, [2.5, 97.5]) if draws else (best, best))
        return {
            "delay_ms": round(best, 1),
            "ci_ms": [round(float(lo), 1), round(float(hi), 1)],
            "rows": int(self.rows.sum()),
            "curve": {
                "delay_ms": [round(float(d), 3) for d in self.delays_ms],
                "rmse": [round(float(r), 6) for r in self.rmse],
            },
        }


def _refined_min(delays: F64, score: F64) -> float:
    """The minimum of ``score`` over ``delays``, refined by a parabola through it and its neighbours."""
    i = int(np.argmin(score))
    if 0 < i < delays.size - 1:
        a, b, c = score[i - 1], score[i], score[i + 1]
        den = a - 2 * b + c
        if den > 0:
            step = float(delays[i + 1] - delays[i])
            return float(delays[i]) + 0.5 * step * float(a - c) / float(den)
    return float(delays[i])


def _basis_scalar(values: F64) -> list[F64]:
    return [values, np.maximum(values, 0.0), np.tanh(values)]


def _design(inputs: DelayInputs, query: I64) -> tuple[F64, npt.NDArray[np.bool_]]:
    """The basis rows for inputs sampled at ``query`` and which rows had every input."""
    cols: list[F64] = []
    ok = np.ones(query.size, dtype=bool)
    for name, (t, v, max_age) in inputs.scalars.items():
        idx, _ = latest_at_or_before(t, query, max_age)
        have = idx >= 0
        x = np.where(have, v[np.maximum(idx, 0)], 0.0)
        usable = inputs.usable.get(name)
        if usable is not None:  # e.g. gaze: a stale or invalid estimate is an input of 0 plus its flag
            good = have & usable[np.maximum(idx, 0)]
            x = np.where(good, x, 0.0)
            cols.append(good.astype(np.float64))
        else:
            ok &= have & np.isfinite(x)
        cols += _basis_scalar(np.nan_to_num(x))
    if inputs.sectors:
        merged: F64 | None = None
        for t, sec, max_age in inputs.sectors:
            idx, _ = latest_at_or_before(t, query, max_age)
            ok &= idx >= 0
            part = sec[np.maximum(idx, 0)]
            merged = part if merged is None else np.maximum(merged, part)
        assert merged is not None
        cols += [merged[:, j] for j in range(merged.shape[1])]
        cols += [merged[:, j] ** 2 for j in range(merged.shape[1])]
    return np.stack(cols, axis=1) if cols else np.zeros((query.size, 0)), ok


def _eval_rows(target_t: I64, rate_hz: float) -> I64:
    """Every demonstrator message, thinned to about ``rate_hz``."""
    if target_t.size < 2:
        return np.arange(target_t.size, dtype=np.int64)
    period = float(np.median(np.diff(target_t)))
    every = max(1, round(1e9 / rate_hz / period)) if period > 0 else 1
    return np.arange(0, target_t.size, every, dtype=np.int64)


def _candidates(
    inputs: DelayInputs, delays_ns: Sequence[int], path: DelayPath | None = None
) -> tuple[I64, F64, list[F64], npt.NDArray[np.bool_], F64 | None]:
    """The evaluated rows' times and targets, their basis rows with the inputs ``d`` before each command per
    candidate ``d`` (and along ``path``), and which rows had every input at every one of them."""
    rows = _eval_rows(inputs.target_t, EVAL_RATE_HZ if path is None else PATH_RATE_HZ)
    t = inputs.target_t[rows]
    y = inputs.target[rows]
    usable = np.all(np.isfinite(y), axis=1)
    along = None
    if path is not None:
        along, ok = _design(inputs, t - path.at(t))
        usable &= ok
    designs = []
    for d in delays_ns:
        X, ok = _design(inputs, t - int(d))
        designs.append(X)
        usable &= ok
    return t, y, designs, usable, along


def delay_curve(inputs: DelayInputs, delays_ns: Sequence[int]) -> DelayCurve | None:
    """Block-CV error of explaining the demonstrator's command from inputs ``d`` earlier, per candidate ``d``.

    ``None`` when the session has too few demonstrator messages with every input (under ``4 * BLOCKS``).
    """
    t, y, designs, usable, _ = _candidates(inputs, delays_ns)
    n = int(usable.sum())
    if n < 4 * BLOCKS:
        return None
    y = y[usable]
    edges = (np.arange(BLOCKS + 1) * n) // BLOCKS
    sse = np.zeros((BLOCKS, len(designs)))
    row_sq = np.zeros((n, len(designs)))
    counts = np.diff(edges).astype(np.float64) * y.shape[1]
    sectors = inputs.sectors[0][1].shape[1] if inputs.sectors else 0
    for j, X in enumerate(designs):
        sse[:, j], _ = _block_cv_sse(X[usable], y, edges)
        _, row_sq[:, j] = _block_cv_sse(_with_hinges(X[usable], sectors), y, edges)
    return DelayCurve(np.asarray(delays_ns, dtype=np.float64) / 1e6, sse, counts, t[usable], row_sq)


def path_curve(inputs: DelayInputs, delays_ns: Sequence[int], path: DelayPath) -> DelayCurve | None:
    """Each row's out-of-fold squared error at every candidate ``d`` under one fit: the hinged basis of the
    inputs sampled along ``path``, fitted on the other blocks, scores the inputs ``d`` before the command.

    :func:`delay_curve` fits anew at each ``d``, so under a delay that varies every fit sees mostly misaligned
    inputs and its minimum can settle far off where the basis misfits; fitted along a path that is roughly
    right, the model is close to the demonstrator's function and each row's error is least near its own
    delay, wherever that is among the candidates (not only near the path). ``None`` as for
    :func:`delay_curve`; ``sse``/``rows`` are those of the rows along the path.
    """
    t, y, designs, usable, along = _candidates(inputs, delays_ns, path)
    assert along is not None
    n = int(usable.sum())
    if n < 4 * BLOCKS:
        return None
    y = y[usable]
    edges = (np.arange(BLOCKS + 1) * n) // BLOCKS
    sectors = inputs.sectors[0][1].shape[1] if inputs.sectors else 0
    fit = _with_hinges(along[usable], sectors)
    mu, sd = _scale(fit)
    Z_along = _standardised(fit, mu, sd)
    weights = _block_weights(Z_along, y, edges)
    row_sq = np.zeros((n, len(designs)))
    for j, X in enumerate(designs):
        Z = _standardised(_with_hinges(X[usable], sectors), mu, sd)
        for k, w in enumerate(weights):
            r = y[edges[k] : edges[k + 1]] - Z[edges[k] : edges[k + 1]] @ w
            row_sq[edges[k] : edges[k + 1], j] = np.sum(r * r, axis=1)
    sse = np.array(
        [[float(np.sum((y[edges[k] : edges[k + 1]] - Z_along[edges[k] : edges[k + 1]] @ w) ** 2))]
         for k, w in enumerate(weights)]
    )
    counts = np.diff(edges).astype(np.float64) * y.shape[1]
    return DelayCurve(np.asarray(delays_ns, dtype=np.float64) / 1e6, sse, counts, t[usable], row_sq)


def _with_hinges(X: F64, sectors: int) -> F64:
    """The basis plus :data:`HINGES` of its ``sectors`` scan-sector columns (they precede their squares, last)."""
    if sectors == 0:
        return X
    sec = X[:, X.shape[1] - 2 * sectors : X.shape[1] - sectors]
    return np.concatenate([X, *(np.maximum(sec - c, 0.0) ** 2 for c in HINGES)], axis=1)


def _scale(X: F64) -> tuple[F64, F64]:
    """Column means and standard deviations (1 where a column is constant)."""
    mu, sd = X.mean(axis=0), X.std(axis=0)
    sd[sd == 0] = 1.0
    return mu, sd


def _standardised(X: F64, mu: F64, sd: F64) -> F64:
    """An intercept column, then ``X`` standardised by ``mu``/``sd``."""
    out: F64 = np.concatenate([np.ones((X.shape[0], 1)), (X - mu) / sd], axis=1)
    return out


def _block_weights(Z: F64, y: F64, edges: I64) -> list[F64]:
    """Ridge weights for each contiguous block ``edges[k]:edges[k+1]``, fitted on the other blocks (normal
    equations per block; the intercept, column 0, unpenalised)."""
    p = Z.shape[1]
    G = np.zeros((BLOCKS, p, p))
    B = np.zeros((BLOCKS, p, y.shape[1]))
    blocks = [slice(int(edges[k]), int(edges[k + 1])) for k in range(BLOCKS)]
    for k, rows in enumerate(blocks):
        zk, yk = Z[rows], y[rows]
        G[k], B[k] = zk.T @ zk, zk.T @ yk
    G_all, B_all = G.sum(axis=0), B.sum(axis=0)
    penalty = RIDGE * Z.shape[0] * np.eye(p)
    penalty[0, 0] = 0.0
    return [np.linalg.solve(G_all - G[k] + penalty, B_all - B[k]) for k in range(BLOCKS)]


def _block_cv_sse(X: F64, y: F64, edges: I64) -> tuple[F64, F64]:
    """Squared error of each contiguous block ``edges[k]:edges[k+1]`` under a ridge fit on the other blocks,
    and of each row."""
    Z = _standardised(X, *_scale(X))
    out = np.zeros(BLOCKS)
    per_row = np.zeros(X.shape[0])
    for k, w in enumerate(_block_weights(Z, y, edges)):
        rows = slice(int(edges[k]), int(edges[k + 1]))
        r = y[rows] - Z[rows] @ w
        out[k] = float(np.sum(r * r))
        per_row[rows] = np.sum(r * r, axis=1)
    return out, per_row


def pool_curves(curves: Sequence[DelayCurve]) -> DelayCurve | None:
    """Several sessions' curves as one (their blocks side by side); ``None`` when there are none."""
    if not curves:
        return None
    return DelayCurve(
        curves[0].delays_ms,
        np.concatenate([c.sse for c in curves], axis=0),
        np.concatenate([c.rows for c in curves]),
    )
