"""Which grid ticks become samples: gaze failures and missing values dropped, each drop given one reason."""

from __future__ import annotations

from collections.abc import Sequence

import polars as pl

from ladpipe.protocol import Protocol

__all__ = ["GAZE_REASONS", "drop_reason"]

GAZE_REASONS = ("gaze_missing", "gaze_invalid", "gaze_stale", "gaze_low_confidence")


def drop_reason(protocol: Protocol, needed: Sequence[str], *, gaze: bool) -> pl.Expr:
    """A string expression: the first reason a tick is dropped, null where it is kept.

    Gaze (when the protocol has a gaze stream): missing (no estimate within the sync tolerance), invalid
    (flagged
    invalid or not a finite angle), stale (older than ``filters.gaze.max_age_ms``), low confidence (below
    ``filters.gaze.min_confidence``, where the stream reports one). Then any needed column that is null
    (``missing_<column>``: its stream had no sample within tolerance), or a non-finite scalar
    (``nonfinite_<column>``).
    """
    cases: list[tuple[pl.Expr, str]] = []
    if gaze:
        max_age = round(protocol.gaze_max_age_ms * 1e6)
        conf = pl.col("gaze_confidence")
        cases += [
            (pl.col("age_gaze_ns").is_null(), "gaze_missing"),
            (
                ~pl.col("gaze_valid").fill_null(True)
                | pl.col("gaze_yaw").is_null()
                | ~pl.col("gaze_yaw").is_finite(),
                "gaze_invalid",
            ),
            (pl.col("age_gaze_ns").abs() > max_age, "gaze_stale"),
            (
                conf.is_not_null() & (conf.is_nan() | (conf < protocol.gaze_min_confidence)),
                "gaze_low_confidence",
            ),
        ]
    for name in needed:
        cases.append((pl.col(name).is_null(), f"missing_{name}"))
    for name in needed:
        if name not in ("scan", "help"):
            cases.append((~pl.col(name).cast(pl.Float64).is_finite(), f"nonfinite_{name}"))
    expr: pl.Expr = pl.lit(None, dtype=pl.String)
    for cond, reason in reversed(cases):
        expr = pl.when(cond.fill_null(False)).then(pl.lit(reason)).otherwise(expr)
    return expr.alias("_drop")
