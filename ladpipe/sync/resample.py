"""Resampling streams onto the grid with polars ``join_asof``: the pure core of ``ladpipe sync``.

A stream is a frame with an int64 ``t_ns`` column (one clock, nanoseconds) and value columns. ``nearest`` takes the
sample nearest each tick within a tolerance; ``previous`` takes the latest sample at or before the tick, no older
than a tolerance (for states such as the help button). Both keep the signed age ``tick - sample time`` (positive:
the sample is older than the tick) and leave nulls where no sample qualifies. Inputs need not be sorted: rows with
equal times are ordered by their values wherever that can change the result, so shuffling a stream's rows never
changes the result. A sorted stream with distinct times (the usual case) costs one comparison pass on top of the
bare join.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import polars as pl

__all__ = ["Resampling", "live_window", "make_grid", "nearest", "order_stream", "previous", "resample_all"]


@dataclass(frozen=True)
class Resampling:
    """One stream to put on the grid: its frame, the name of its age column, tolerance, and whether it is a
    state (nearest-previous) rather than continuous (nearest)."""

    name: str
    frame: pl.DataFrame
    tolerance_ns: int
    state: bool = False
    #: The caller has already established that the frame's times strictly increase (see :func:`nearest`).
    strictly_increasing: bool = False


#: Times compared per chunk by the strict-order check.
_CHUNK = 1 << 16

def _tie_broken(stream: pl.DataFrame, on: str) -> pl.DataFrame:
    """Sorted by time, equal times ordered by every other (non-list) column: one order for any row order."""
    keys = [on, *(c for c, d in stream.schema.items() if c != on and not isinstance(d, pl.List | pl.Array))]
    return stream.sort(keys, nulls_last=True, maintain_order=True).with_columns(pl.col(on).set_sorted())


def _strictly_increasing(t: npt.NDArray[np.int64]) -> bool:
    """Every time later than the one before: one comparison pass in cache-sized chunks (no stream-sized
    temporary)."""
    buf = np.empty(min(_CHUNK, max(t.size - 1, 0)), dtype=bool)
    for lo in range(0, t.size - 1, _CHUNK):
        hi = min(lo + _CHUNK, t.size - 1)
        part = buf[: hi - lo]
        np.greater(t[lo + 1 : hi + 1], t[lo:hi], out=part)
        if not part.all():
            return False
    return True


def _ordered(stream: pl.DataFrame, on: str = "t_ns") -> tuple[pl.DataFrame, bool]:
    """``stream`` without null times and sorted by time, and whether its row order is already canonical.

    Canonical means a function of the rows alone, whatever order they came in: true when times strictly
    increase (no ties to order) or after a value tie-break sort; false only for a sorted stream with equal
    times, whose tied rows keep their input order (:func:`_asof` checks whether such a tie is ever chosen).
    """
    t = stream.get_column(on)
    if t.null_count():
        stream = stream.filter(pl.col(on).is_not_null())
        t = stream.get_column(on)
    if _strictly_increasing(t.to_numpy()):
        return stream.with_columns(pl.col(on).set_sorted()), True
    if t.is_sorted():
        return stream.with_columns(pl.col(on).set_sorted()), False
    return _tie_broken(stream, on), True


def order_stream(stream: pl.DataFrame, on: str = "t_ns") -> pl.DataFrame:
    """``stream`` without null times, sorted by time; a no-op (bar the sorted flag) for a sorted stream.

    A sorted stream keeps its row order among equal times; :func:`nearest` and :func:`previous` re-break ties
    by value only where a tied time is actually chosen.
    """
    return _ordered(stream, on)[0]


def live_window(streams: Sequence[pl.DataFrame], on: str = "t_ns") -> tuple[int, int] | None:
    """``(start, end)`` in which every stream has samples: latest first sample to earliest last sample."""
    starts, ends = [], []
    for s in streams:
        t = s.get_column(on).drop_nulls()
        if t.len() == 0:
            return None
        starts.append(int(t.min()))  # type: ignore[arg-type]
        ends.append(int(t.max()))  # type: ignore[arg-type]
    start, end = max(starts), min(ends)
    return (start, end) if start <= end else None


def make_grid(start_ns: int, end_ns: int, period_ns: int) -> pl.DataFrame:
    """Ticks at whole multiples of ``period_ns`` inside ``[start_ns, end_ns]`` (deterministic across
    sessions)."""
    if period_ns <= 0:
        raise ValueError(f"grid period must be positive, got {period_ns} ns")
    first = -(-start_ns // period_ns) * period_ns  # exact integer ceiling
    n = (end_ns - first) // period_ns + 1 if end_ns >= first else 0
    return pl.DataFrame(
        {"t_ns": pl.int_range(0, n, eager=True, dtype=pl.Int64) * period_ns + first}
    ).with_columns(pl.col("t_ns").set_sorted())


def _asof(
    grid: pl.DataFrame, stream: pl.DataFrame, name: str, tolerance_ns: int, strategy: str, *, known: bool
) -> pl.DataFrame:
    if known:  # proven by the caller: no order pass (the null count is metadata)
        if stream.get_column("t_ns").null_count():
            stream = stream.filter(pl.col("t_ns").is_not_null())
        right, canonical = stream.with_columns(pl.col("t_ns").set_sorted()), True
    else:
        right, canonical = _ordered(stream)
    joined = _join(grid, right, tolerance_ns, strategy)
    if not canonical and _chosen_tie(right.get_column("t_ns"), joined.get_column("_t")):
        joined = _join(grid, _tie_broken(right, "t_ns"), tolerance_ns, strategy)
    age = (pl.col("t_ns") - pl.col("_t")).alias(f"age_{name}_ns")
    return joined.with_columns(age).drop("_t")


def _chosen_tie(t: pl.Series, chosen: pl.Series) -> bool:
    """Whether any chosen sample time is shared by two or more rows of the sorted times ``t``."""
    tv = t.to_numpy()
    shared = tv[1:][tv[1:] == tv[:-1]]
    return bool(shared.size) and bool(np.isin(chosen.drop_nulls().to_numpy(), shared).any())


def _join(grid: pl.DataFrame, right: pl.DataFrame, tolerance_ns: int, strategy: str) -> pl.DataFrame:
    """The bare ``join_asof`` plus the chosen sample's time ``_t`` (a zero-copy alias of the key)."""
    return grid.join_asof(
        right.with_columns(pl.col("t_ns").alias("_t")),
        on="t_ns",
        strategy=strategy,  # type: ignore[arg-type]
        tolerance=tolerance_ns,
        check_sortedness=False,
    )


def resample_all(grid: pl.DataFrame, streams: Sequence[Resampling]) -> pl.DataFrame:
    """Every stream onto ``grid`` side by side: each joined on the bare grid, then stacked horizontally."""
    parts = [grid]
    for r in streams:
        step = previous if r.state else nearest
        parts.append(
            step(grid, r.frame, r.name, r.tolerance_ns, strictly_increasing=r.strictly_increasing).drop("t_ns")
        )
    return pl.concat(parts, how="horizontal")


def nearest(
    grid: pl.DataFrame, stream: pl.DataFrame, name: str, tolerance_ns: int, *, strictly_increasing: bool = False
) -> pl.DataFrame:
    """Grid joined with the nearest sample of ``stream`` within ``tolerance_ns`` (nulls beyond), plus its age.

    ``strictly_increasing=True`` skips the order pass: only for a stream whose non-null times the caller has
    already proven to strictly increase (``sync_session`` knows it from the per-topic quality pass).
    """
    return _asof(grid, stream, name, tolerance_ns, "nearest", known=strictly_increasing)


def previous(
    grid: pl.DataFrame, stream: pl.DataFrame, name: str, tolerance_ns: int, *, strictly_increasing: bool = False
) -> pl.DataFrame:
    """Grid joined with the latest sample at or before each tick, at most ``tolerance_ns`` old, plus its age.

    ``strictly_increasing`` as for :func:`nearest`.
    """
    return _asof(grid, stream, name, tolerance_ns, "backward", known=strictly_increasing)
