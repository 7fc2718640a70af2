"""Per-topic data quality: rate, gaps, messages out of order, duplicates (on the recorder's log clock)."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["GAP_FACTOR", "topic_quality"]

#: An interval longer than this many median periods counts as a gap.
GAP_FACTOR = 2.5


def topic_quality(log_ns: npt.NDArray[np.int64], stamp_ns: npt.NDArray[np.int64] | None) -> dict[str, Any]:
    """Rate and gaps over sorted log times; out-of-order counts over the rows as stored (log and stamp)."""
    n = int(log_ns.size)
    out: dict[str, Any] = {
        "count": n,
        "first_ns": None,
        "last_ns": None,
        "rate_hz": 0.0,
        "median_period_ns": None,
        "gaps": 0,
        "gap_total_ns": 0,
        "max_gap_ns": 0,
        "out_of_order_log": 0,
        "out_of_order_stamp": 0,
        "duplicates": 0,
    }
    if n == 0:
        return out
    stored = np.diff(log_ns)
    out["out_of_order_log"] = int(np.count_nonzero(stored < 0))
    # rows as stored are usually in log order already: then they are their own sorted times
    t, dt = (log_ns, stored) if not out["out_of_order_log"] else (np.sort(log_ns), None)
    out["first_ns"], out["last_ns"] = int(t[0]), int(t[-1])
    if stamp_ns is not None and stamp_ns.size == n:
        out["out_of_order_stamp"] = int(np.count_nonzero(np.diff(stamp_ns) < 0))
    if n < 2:
        return out
    dt = np.diff(t) if dt is None else dt
    span = int(t[-1] - t[0])
    out["rate_hz"] = round((n - 1) / (span / 1e9), 4) if span > 0 else 0.0
    med = float(np.median(dt))
    out["median_period_ns"] = round(med)
    out["duplicates"] = int(np.count_nonzero(dt == 0))
    gaps = dt[dt > GAP_FACTOR * med] if med > 0 else dt[:0]
    out["gaps"] = int(gaps.size)
    out["gap_total_ns"] = int(gaps.sum())
    out["max_gap_ns"] = int(dt.max())
    return out
