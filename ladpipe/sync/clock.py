"""Clock handling: header-stamp offset and drift against the recorder's log time.

For a stream with header stamps, ``d = log_time - stamp`` is the transport delay plus, when the stamps come
from
another computer (the demonstrator's PC), that clock's offset and drift. A straight line fitted to ``d``
over log
time gives the drift; its lower envelope (the 1st percentile of the residuals, i.e. the fastest deliveries)
gives
the offset, assuming the fastest messages arrive with next to no delay. Correcting a remote stamp adds that
line
back, which puts it on the recorder's clock while keeping its own timing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["ClockFit", "fit_clock"]

#: A stream whose median delay exceeds this is treated as stamped by another computer (when not configured).
REMOTE_THRESHOLD_NS = 50_000_000


@dataclass(frozen=True)
class ClockFit:
    """``log_time - stamp ~= offset_ns + drift * (log_time - t0_ns)`` for the fastest deliveries."""

    t0_ns: int
    offset_ns: float
    drift: float
    median_delay_ns: float
    residual_std_ns: float
    n: int

    def correct(
        self, stamp_ns: npt.NDArray[np.int64], log_ns: npt.NDArray[np.int64]
    ) -> npt.NDArray[np.int64]:
        """Remote stamps mapped onto the log clock (the line evaluated at each message's log time)."""
        shift = self.offset_ns + self.drift * (log_ns - self.t0_ns).astype(np.float64)
        return stamp_ns + np.rint(shift).astype(np.int64)

    def to_dict(self) -> dict[str, Any]:
        """As the stamping clock against the log clock: ``stamp - log`` at ``t0`` (fastest delivery included)
        and the stamping clock's drift."""
        return {
            "clock_offset_ns": round(-self.offset_ns),
            "clock_drift_ppm": round(-self.drift * 1e6, 3),
            "median_delay_ns": round(self.median_delay_ns),
            "residual_std_ns": round(self.residual_std_ns),
            "t0_ns": self.t0_ns,
            "samples": self.n,
        }


def fit_clock(stamp_ns: npt.NDArray[np.int64], log_ns: npt.NDArray[np.int64]) -> ClockFit | None:
    """Fit offset and drift of ``stamp`` against ``log`` time; ``None`` with fewer than two stamped
    samples."""
    ok = stamp_ns > 0
    stamp, log = stamp_ns[ok], log_ns[ok]
    if stamp.size < 2:
        return None
    t0 = int(log.min())
    x = (log - t0).astype(np.float64)
    d = (log - stamp).astype(np.float64)
    drift, intercept = np.polyfit(x, d, 1) if np.ptp(x) > 0 else (0.0, float(np.mean(d)))
    resid = d - (intercept + drift * x)
    floor = float(np.percentile(resid, 1.0))
    return ClockFit(
        t0_ns=t0,
        offset_ns=float(intercept) + floor,
        drift=float(drift),
        median_delay_ns=float(np.median(d)),
        residual_std_ns=float(np.std(resid)),
        n=int(stamp.size),
    )
