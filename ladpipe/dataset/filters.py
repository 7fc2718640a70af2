"""Which grid ticks become samples: gaze failures and missing values dropped, each drop given one reason."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import polars as pl

from ladpipe.runtime.sampling import GAZE_REASONS, SamplingPlan
from ladpipe.sync.plan import gaze_codes

__all__ = ["GAZE_REASONS", "drop_reasons"]


def drop_reasons(frame: pl.DataFrame, plan: SamplingPlan, needed: Sequence[str]) -> pl.Series:
    """Per tick of a synced ``frame``, the first reason it is dropped (null where it is kept), named ``_drop``.

    Gaze (where the plan has a gaze rule): the plan's :class:`~ladpipe.runtime.sampling.GazeRule`, the very rule
    the chair falls back by (missing: no estimate within the gaze stream's maximum age; invalid; stale; low
    confidence). Then any needed column that is null (``missing_<column>``: its stream had no sample within its
    maximum age), or a non-finite scalar (``nonfinite_<column>``).
    """
    cases: list[tuple[pl.Expr, str]] = []
    for name in needed:
        cases.append((pl.col(name).is_null(), f"missing_{name}"))
    for name in needed:
        if name not in ("scan", "help"):
            cases.append((~pl.col(name).cast(pl.Float64).is_finite(), f"nonfinite_{name}"))
    expr: pl.Expr = pl.lit(None, dtype=pl.String)
    for cond, reason in reversed(cases):
        expr = pl.when(cond.fill_null(False)).then(pl.lit(reason)).otherwise(expr)
    rest = frame.select(expr.alias("_drop")).to_series()
    if plan.gaze is None:
        return rest
    codes = gaze_codes(plan.gaze, frame, frame.get_column("age_gaze_ns"))
    gaze = pl.Series("_drop", np.asarray(codes, dtype=np.uint32)).replace_strict(
        {0: None, **dict(enumerate(GAZE_REASONS, 1))}, return_dtype=pl.String)
    return gaze.zip_with(gaze.is_not_null(), rest)
