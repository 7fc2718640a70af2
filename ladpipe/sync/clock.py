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

The checks that a clock can be trusted: log times inside the recording's span (:func:`recording_span`), stamps
on their stream's line (:func:`stamp_jumps`), and the line itself within :data:`MAX_DRIFT_PPM` and
:data:`MAX_RESIDUAL_NS` (:func:`fit_problems`). Sync fails a session on what they find, or drops the messages
they spoil where the user allows it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ladpipe.runtime.sampling import MAX_SILENCE_NS

__all__ = [
    "JUMP_NS",
    "MAX_DRIFT_PPM",
    "MAX_RESIDUAL_NS",
    "MAX_SILENCE_NS",
    "ClockFit",
    "fit_clock",
    "fit_problems",
    "recording_span",
    "stamp_jumps",
]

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


#: Limits of a believable clock fit: a stamping clock drifting more than this against the recorder's, or
#: scattering about its line more than this (transport jitter is milliseconds), has been reset or is broken.
MAX_DRIFT_PPM = 1000.0
MAX_RESIDUAL_NS = 250_000_000
#: A stamp this far off its stream's clock line has jumped (a clock stepped, a bogus stamp).
JUMP_NS = 1_000_000_000


def recording_span(logs: list[npt.NDArray[np.int64]]) -> tuple[int, int]:
    """The first and last log time of the recording: the run of its streams' messages, all together, that
    holds the most of them, split wherever the whole recording falls silent for more than
    :data:`MAX_SILENCE_NS` (so a sparse stream, such as a button pressed twice, stays inside it)."""
    t = np.sort(np.concatenate(logs)) if logs else np.zeros(0, np.int64)
    if t.size == 0:
        return 0, -1
    run = np.concatenate([[0], np.cumsum(np.diff(t) > MAX_SILENCE_NS)])
    main = run == np.bincount(run).argmax()
    return int(t[main][0]), int(t[main][-1])


def stamp_jumps(stamp_ns: npt.NDArray[np.int64], log_ns: npt.NDArray[np.int64]) -> npt.NDArray[np.bool_]:
    """Stamped rows more than :data:`JUMP_NS` off the line that the stream's consistent majority follows
    (``log - stamp`` against log time, fitted to the rows near its median)."""
    ok = stamp_ns > 0
    bad = np.zeros(stamp_ns.size, bool)
    if np.count_nonzero(ok) < 2:
        return bad
    x = (log_ns - log_ns[ok].min()).astype(np.float64)
    d = log_ns.astype(np.float64) - stamp_ns.astype(np.float64)
    near = ok & (np.abs(d - np.median(d[ok])) <= JUMP_NS)
    if np.count_nonzero(near) >= 2 and np.ptp(x[near]) > 0:
        slope, intercept = np.polyfit(x[near], d[near], 1)
        near = np.abs(d - (intercept + slope * x)) <= JUMP_NS
    bad[:] = ok & ~near
    return bad


def fit_problems(fit: ClockFit) -> list[str]:
    """What in ``fit`` is past :data:`MAX_DRIFT_PPM` or :data:`MAX_RESIDUAL_NS` (empty where it holds)."""
    out = []
    if abs(fit.drift) * 1e6 > MAX_DRIFT_PPM:
        out.append(f"drift {abs(fit.drift) * 1e6:.0f} ppm (limit {MAX_DRIFT_PPM:g})")
    if fit.residual_std_ns > MAX_RESIDUAL_NS:
        out.append(f"residual {fit.residual_std_ns / 1e9:.3g} s (limit {MAX_RESIDUAL_NS / 1e9:g} s)")
    return out
