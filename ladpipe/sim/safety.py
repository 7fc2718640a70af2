"""The safety layer: slows the chair near obstacles seen by the scanners and halts it at ``safety_stop``.

As in the paper it never steers: it scales the linear command by the clearance in the direction of travel
(obstacle points in the chair's swept corridor ahead or behind), and halves rotation when anything is within
``safety_turn`` of the footprint.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ladpipe.sim.config import ChairConfig

__all__ = ["Clearance", "clearance", "safe_command"]


@dataclass(frozen=True)
class Clearance:
    """Distances (m) from the footprint: ahead and behind in its corridor, and nearest anywhere."""

    front: float
    back: float
    near: float


def clearance(  # noqa: PLR0917 (flat beam arrays, one call site)
    ranges: npt.NDArray[np.float32],
    local_x: npt.NDArray[np.float64],
    local_y: npt.NDArray[np.float64],
    cos_a: npt.NDArray[np.float64],
    sin_a: npt.NDArray[np.float64],
    chair: ChairConfig,
) -> Clearance:
    """Clearances from flat arrays of every beam's range and its mount position and direction in base_link."""
    r = ranges.astype(np.float64).ravel()
    ok = np.isfinite(r)
    px = local_x[ok] + r[ok] * cos_a[ok]
    py = local_y[ok] + r[ok] * sin_a[ok]
    corridor = np.abs(py) < chair.half_width + 0.05
    ahead = corridor & (px > chair.front - 0.02)
    behind = corridor & (px < chair.back + 0.02)
    front = float(np.min(px[ahead] - chair.front)) if ahead.any() else np.inf
    back = float(np.min(chair.back - px[behind])) if behind.any() else np.inf
    dx = np.maximum(np.maximum(chair.back - px, px - chair.front), 0.0)
    dy = np.maximum(np.abs(py) - chair.half_width, 0.0)
    near = float(np.min(np.hypot(dx, dy))) if px.size else np.inf
    return Clearance(max(front, 0.0), max(back, 0.0), near)


def safe_command(lin: float, ang: float, c: Clearance, chair: ChairConfig) -> tuple[float, float]:
    """The command after the safety layer."""
    span = chair.safety_slow - chair.safety_stop
    if lin > 0.0:
        lin *= min(1.0, max(0.0, (c.front - chair.safety_stop) / span))
    elif lin < 0.0:
        lin *= min(1.0, max(0.0, (c.back - chair.safety_stop) / span))
    if c.near < chair.safety_turn:
        ang *= 0.5
    return lin, ang
