"""The sync grid: ticks at whole multiples of the protocol's period (the same instants in every session)."""

from __future__ import annotations

import polars as pl

__all__ = ["make_grid"]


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
