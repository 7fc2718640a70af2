"""The demonstrator's reaction delay over a session: steady, or wandering with her attention and the link.

A wandering delay is ``delay + swing * (0.6 sin(2 pi t / slow + a) + 0.4 sin(2 pi t / fast + b))`` seconds at
``t`` seconds into the session, so it stays within ``delay +- swing``; the phases are drawn per session. The
session's ``sessions.yaml`` entry records the parameters (``demonstrator_delay_wander``) so the truth can be
evaluated at any time with :func:`delay_at`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from ladpipe.sim.config import DemonstratorConfig

__all__ = ["delay_at", "wander", "wander_problem"]

#: Shares of the swing taken by the slow and the faster sinusoid (they sum to 1).
SHARES = (0.6, 0.4)


def wander_problem(delay: float, swing: float) -> str | None:
    """What is wrong with a mean reaction delay and its swing, in one line (``None``: nothing): the swing is a
    non-negative number of seconds, and the delay stays positive over it (else she would react to inputs logged
    after her own command)."""
    if not (math.isfinite(swing) and swing >= 0):
        return f"--delay-swing must be a non-negative number of seconds, got {swing!r}"
    if not (math.isfinite(delay) and delay > swing):
        return f"--delay-swing {swing!r} s must be below the mean reaction delay ({delay!r} s): it would go negative"
    return None


def wander(cfg: DemonstratorConfig, start_ns: int, rng: np.random.Generator) -> dict[str, Any] | None:
    """The session's wandering-delay parameters (``None`` for a steady delay, drawing nothing)."""
    if cfg.delay_swing <= 0:
        return None
    phases = rng.uniform(0.0, 2 * math.pi, 2)
    return {
        "start_ns": int(start_ns),
        "mean_s": cfg.delay,
        "swing_s": cfg.delay_swing,
        "periods_s": [cfg.delay_slow_period, cfg.delay_fast_period],
        "phases_rad": [float(p) for p in phases],
    }


def delay_at(params: Mapping[str, Any], t_ns: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """The demonstrator's delay (s) at log times ``t_ns`` for the parameters :func:`wander` drew."""
    t = (np.asarray(t_ns, dtype=np.float64) - float(params["start_ns"])) * 1e-9
    out = np.full(t.shape, float(params["mean_s"]))
    for share, period, phase in zip(SHARES, params["periods_s"], params["phases_rad"], strict=True):
        out += float(params["swing_s"]) * share * np.sin(2 * math.pi * t / float(period) + float(phase))
    return out
