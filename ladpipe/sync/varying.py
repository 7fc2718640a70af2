"""A reaction delay that may vary in time: a smooth path over the candidate delays, chosen by cross-validation.

Each session's :class:`~ladpipe.sync.alignment.DelayCurve` keeps every evaluated row's out-of-fold squared
error at every candidate delay. Summed into knots ``KNOT_S`` apart and smoothed over a Gaussian window, they
give a local curve per knot; a dynamic-programming (Viterbi) path over the candidates minimises the local
error plus ``penalty`` times the squared step between neighbouring knots, so the path follows the delay where
the data pin it down and stays smooth where they do not. A steady delay is the limit of an infinite penalty.

Which (window, penalty), and whether a varying delay at all, is chosen on the training sessions by a second
cross-validation, first on the per-candidate curves and, where they say varying, again on curves fitted along
the path they give (which decides: see :func:`choose_smoothing`). Each time the rows are cut into chunks
(``CHUNK_S``, then ``PATH_CHUNK_S``), the path is estimated from every other chunk and scored on the chunks in
between (its value there comes from the neighbours only), and the other way round.
The varying delay is taken only where it wins on more chunks than it loses by more than ``Z`` binomial
standard errors (a sign test: robust to the few chunks where either pairing fails badly) and its held-out error
is lower in all, each chunk's difference clipped to ``CLIP_MAD`` median absolute differences (where the basis
extrapolates, one or two chunks can err a hundred times more than the rest under any delay and must not
decide alone), so a steady demonstrator keeps its steady estimate.

The path itself is then refined: a path from the per-candidate fits (each fitted on inputs at one delay, so
under a delay that varies every fit is misaligned on most rows and its minimum can settle far off where the
basis misfits) is only a start; one fit of the basis along it (:func:`~ladpipe.sync.alignment.path_curve`)
scores every candidate, its path is the next start, :data:`REFITS` times.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ladpipe.arrays import F64, I64
from ladpipe.sync.alignment import DelayCurve, DelayInputs, DelayPath, path_curve

__all__ = ["Smoothing", "choose_smoothing", "delay_path"]


#: Spacing of the path's knots (s).
KNOT_S = 0.5
#: Length of the chunks the selection holds out in turn (s), and of the band's bootstrap chunks.
CHUNK_S = 2.0
#: ... in the second selection, on the fits along the path: shorter, so that a held-out chunk's path, inferred from
#: its neighbours, is not made to bridge gaps that reward a smoother path than all the rows need.
PATH_CHUNK_S = 1.0
#: Windows (Gaussian std, s) and penalties (relative squared error per squared candidate step) tried.
WINDOWS_S = (0.5, 1.0, 2.0)
PENALTIES = (0.01, 0.1)
#: The fastest a path may change (s of delay per s): a jump faster than attention drifts is a local alias.
MAX_RATE = 0.04
#: Penalties are per squared step of this many ms, whatever the candidates' spacing.
PENALTY_STEP_MS = 10.0
#: Passes that refine the path: the basis fitted once on the inputs along it scores every candidate.
REFITS = 2
#: Binomial standard errors by which the varying delay must win more held-out chunks than it loses.
Z = 2.0
#: Each held-out chunk's difference in error counts at most this many median absolute differences in the sum.
CLIP_MAD = 5.0
#: Chunk-bootstrap resamples for the path's band.
BOOTSTRAP = 100


@dataclass(frozen=True)
class Smoothing:
    """How smooth the delay path is: the local window (Gaussian std, s) and the step penalty."""

    window_s: float
    penalty: float

    def to_dict(self) -> dict[str, float]:
        return {"window_s": self.window_s, "penalty": self.penalty}


def _knots(t: I64) -> tuple[I64, I64]:
    """Knot times covering ``t`` and each row's knot."""
    step = round(KNOT_S * 1e9)
    start = int(t[0])
    idx = ((t - start) // step).astype(np.int64)
    knots = start + step * np.arange(int(idx[-1]) + 1, dtype=np.int64) + step // 2
    return knots, idx


def _local(curve: DelayCurve, weight: F64, idx: I64, nk: int, window_s: float) -> F64:
    """Weighted local mean squared error per knot and candidate, smoothed over the window."""
    assert curve.row_sq is not None
    sums = np.zeros((nk, curve.row_sq.shape[1]))
    np.add.at(sums, idx, curve.row_sq * weight[:, None])
    counts = np.zeros(nk)
    np.add.at(counts, idx, weight)
    sigma = window_s / KNOT_S
    s = gaussian_filter1d(sums, sigma, axis=0, mode="constant")
    c = gaussian_filter1d(counts, sigma, mode="constant")
    out: F64 = s / np.maximum(c, 1e-12)[:, None]
    return out


def _viterbi(cost: F64, penalty: float, max_step: int) -> I64:
    """The candidate index per knot minimising ``sum(cost) + penalty * sum(step**2)`` (steps in candidates,
    at most ``max_step`` from one knot to the next)."""
    nk, nc = cost.shape
    j = np.arange(nc)
    step = np.abs(j[:, None] - j[None, :])  # [from, to]
    jump = np.where(step <= max_step, penalty * step**2.0, np.inf)
    acc = cost[0].copy()
    back = np.zeros((nk, nc), dtype=np.int64)
    for k in range(1, nk):
        total = acc[:, None] + jump
        back[k] = np.argmin(total, axis=0)
        acc = total[back[k], j] + cost[k]
    path = np.zeros(nk, dtype=np.int64)
    path[-1] = int(np.argmin(acc))
    for k in range(nk - 1, 0, -1):
        path[k - 1] = back[k, path[k]]
    return path


def _path_index(curve: DelayCurve, weight: F64, smoothing: Smoothing | None) -> F64:
    """Candidate index (fractional) per knot; ``None`` smoothing: the steady minimum."""
    assert curve.row_t is not None and curve.row_sq is not None
    knots, idx = _knots(curve.row_t)
    if smoothing is None:
        total = (curve.row_sq * weight[:, None]).sum(axis=0)
        return np.full(knots.size, float(np.argmin(total)))
    local = _local(curve, weight, idx, knots.size, smoothing.window_s)
    scale = float(np.min(local.mean(axis=0)))
    cost = local / max(scale, 1e-12)
    step_ms = float(curve.delays_ms[1] - curve.delays_ms[0]) if curve.delays_ms.size > 1 else 1.0
    max_step = max(1, int(np.ceil(MAX_RATE * KNOT_S * 1e3 / step_ms - 1e-9)))
    penalty = smoothing.penalty * (step_ms / PENALTY_STEP_MS) ** 2
    path = _viterbi(cost, penalty, max_step).astype(np.float64)
    out: F64 = gaussian_filter1d(path, 1.0, mode="nearest")
    return out


def _at_rows(curve: DelayCurve, index: F64) -> F64:
    """Each row's squared error at the path's (fractional) candidate index, interpolated between candidates."""
    assert curve.row_t is not None and curve.row_sq is not None
    _, idx = _knots(curve.row_t)
    f = index[idx]
    lo = np.clip(np.floor(f).astype(np.int64), 0, curve.row_sq.shape[1] - 1)
    hi = np.minimum(lo + 1, curve.row_sq.shape[1] - 1)
    a = f - lo
    r = np.arange(f.size)
    out: F64 = (1 - a) * curve.row_sq[r, lo] + a * curve.row_sq[r, hi]
    return out


def _held_out(curve: DelayCurve, smoothing: Smoothing | None, chunk_s: float) -> F64:
    """Squared error per ``chunk_s`` chunk, each chunk scored by a path estimated from the chunks of the other
    parity."""
    assert curve.row_t is not None
    chunk = ((curve.row_t - curve.row_t[0]) // round(chunk_s * 1e9)).astype(np.int64)
    out = np.zeros(int(chunk[-1]) + 1)
    for parity in (0, 1):
        fit = (chunk % 2 != parity).astype(np.float64)
        err = _at_rows(curve, _path_index(curve, fit, smoothing))
        held = chunk % 2 == parity
        np.add.at(out, chunk[held], err[held])
    return out


def choose_smoothing(
    curves: Sequence[DelayCurve], inputs: Sequence[DelayInputs]
) -> tuple[Smoothing | None, dict[str, Any]]:
    """The smoothing for one demonstrator's training sessions (``curves`` and their ``inputs``), or ``None``
    (steady); and the record of why.

    Cross-validated twice: on the per-candidate curves, and where those say varying, again on each session's
    curve fitted along the path they give (:func:`~ladpipe.sync.alignment.path_curve`), which decides and
    picks the smoothing. Under per-candidate fits a steady demonstrator whose basis misfits differently in
    different stretches of a course can make neighbouring chunks prefer the same wrong delay, so that a path
    wins held-out chunks; fitted along that path, the basis no longer rewards it.
    """
    first, record = _cross_validate(curves, CHUNK_S)
    if first is None:
        return None, record
    along = []
    for curve, own in zip(curves, inputs, strict=True):
        if curve.row_t is not None and curve.row_t.size > 1:
            delays = [round(float(d) * 1e6) for d in curve.delays_ms]
            refit = path_curve(own, delays, _start(curve, first))
            if refit is not None:
                along.append(refit)
    chosen, again = _cross_validate(along, PATH_CHUNK_S)
    summary = {k: record[k] for k in ("chosen", "steady_rmse", "best", "z", "clipped_gain")}
    return chosen, {**again, "per_candidate_fits": summary}


def _start(curve: DelayCurve, smoothing: Smoothing) -> DelayPath:
    """The path from a session's per-candidate curve, all its rows: where the refits start."""
    assert curve.row_t is not None
    knots, _ = _knots(curve.row_t)
    return DelayPath(knots, _to_ns(curve, _path_index(curve, np.ones(curve.row_t.size), smoothing)))


def _cross_validate(curves: Sequence[DelayCurve], chunk_s: float) -> tuple[Smoothing | None, dict[str, Any]]:
    """The smoothing whose held-out error over ``curves`` (``chunk_s`` chunks) is least, or ``None`` (steady) unless
    it beats the steady delay by the sign test and in all; and the record of why."""
    usable = [c for c in curves if c.row_t is not None and c.row_t.size > 1]
    if not usable:
        return None, {"chosen": "steady", "why": "no session with rows to cross-validate"}
    steady = np.concatenate([_held_out(c, None, chunk_s) for c in usable])
    rows = float(sum(c.row_t.size for c in usable if c.row_t is not None))
    tried = []
    best: tuple[float, Smoothing, F64] | None = None
    for w in WINDOWS_S:
        for p in PENALTIES:
            sm = Smoothing(w, p)
            err = np.concatenate([_held_out(c, sm, chunk_s) for c in usable])
            tried.append({**sm.to_dict(), "rmse": round(float(np.sqrt(err.sum() / rows)), 6)})
            if best is None or err.sum() < best[0]:
                best = (float(err.sum()), sm, err)
    assert best is not None
    diff = steady - best[2]
    changed = diff[diff != 0]
    n = changed.size
    z = float((np.sum(changed > 0) - n / 2) / np.sqrt(n / 4)) if n else 0.0
    cap = CLIP_MAD * float(np.median(np.abs(changed))) if n else 0.0
    gain = float(np.clip(diff, -cap, cap).sum())
    chosen = best[1] if z > Z and gain > 0 else None
    record = {
        "chosen": "varying" if chosen is not None else "steady",
        "rule": f"varying where its held-out error is lower on more chunks than the steady delay's, by more than "
        f"{Z} binomial standard errors (sign test over {chunk_s} s chunks, every other one held out), and lower "
        f"in all with each chunk's difference clipped to {CLIP_MAD} median absolute differences",
        "steady_rmse": round(float(np.sqrt(steady.sum() / rows)), 6),
        "best": {**best[1].to_dict(), "rmse": round(float(np.sqrt(best[0] / rows)), 6)},
        "z": round(z, 3),
        "clipped_gain": round(gain, 6),
        "tried": tried,
    }
    return chosen, record


def delay_path(
    curve: DelayCurve, smoothing: Smoothing, inputs: DelayInputs, seed: int = 0
) -> tuple[DelayPath, dict[str, Any]]:
    """The session's delay path from all its rows, refined :data:`REFITS` times, and its record with a 95 %
    chunk-bootstrap band of the last pass (given the one before): the path plus or minus the 95th percentile of
    the resampled paths' distance from it at each knot. Symmetric on purpose: the resampled paths sit lopsided
    about the path (a chunk left out frees the path there to one side), so their 2.5-97.5 percentiles leave the
    truth out far more often than one time in twenty."""
    base = _start(curve, smoothing)
    delays = [round(float(d) * 1e6) for d in curve.delays_ms]
    last: DelayCurve | None = None
    for _ in range(REFITS):
        along = path_curve(inputs, delays, base)
        if along is None or along.row_t is None:
            break
        at, _ = _knots(along.row_t)
        base, last = DelayPath(at, _to_ns(along, _path_index(along, np.ones(along.row_t.size), smoothing))), along
    draws = base.delay_ns[None, :]
    if last is not None and last.row_t is not None:
        chunk = ((last.row_t - last.row_t[0]) // round(CHUNK_S * 1e9)).astype(np.int64)
        rng = np.random.default_rng(seed)
        draws = np.stack(
            [
                _to_ns(last, _path_index(last, rng.poisson(1.0, int(chunk[-1]) + 1)[chunk], smoothing))
                for _ in range(BOOTSTRAP)
            ]
        )
    half = np.percentile(np.abs(draws - base.delay_ns[None, :]), 95, axis=0)
    lo, hi = (base.delay_ns - half) / 1e6, (base.delay_ns + half) / 1e6
    record = {
        "clock": "log time (ns) of the demonstrator's commands",
        "t_ns": [int(t) for t in base.knots_ns],
        "delay_ms": [round(float(d) / 1e6, 1) for d in base.delay_ns],
        "band_ms": [[round(float(v), 1) for v in lo], [round(float(v), 1) for v in hi]],
        "band": f"95 %: the path plus or minus the 95th percentile of {BOOTSTRAP} {CHUNK_S} s chunk-bootstrap "
        "paths' distance from it (the rows' noise given the path before; not the smoothing's bias)",
        "mean_ms": round(float(base.delay_ns.mean()) / 1e6, 1),
        "smoothing": smoothing.to_dict(),
        "refits": REFITS,
    }
    return base, record


def _to_ns(curve: DelayCurve, index: F64) -> F64:
    """Fractional candidate indices as delays (ns)."""
    out: F64 = np.interp(index, np.arange(curve.delays_ms.size), curve.delays_ms) * 1e6
    return out
