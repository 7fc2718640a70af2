"""What the chair hands the policy at a tick, and what it gets back. Times are nanoseconds on the chair's
clock."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from ladpipe.runtime.features import ScannerGeometry

__all__ = ["Command", "Gaze", "Observation", "Prediction", "Scan"]


@dataclass(frozen=True)
class Scan:
    """One LaserScan's ranges (m, NaN/Inf as the driver reports them), when it arrived, and optionally its
    layout
    and mount (the manifest's geometry for this scanner is used when ``geometry`` is ``None``)."""

    ranges: npt.ArrayLike
    stamp_ns: int | None = None
    geometry: ScannerGeometry | None = None


@dataclass(frozen=True)
class Gaze:
    """The gaze estimate: yaw (rad), whether the tracker trusts it, its confidence, when it arrived."""

    yaw: float
    valid: bool = True
    confidence: float = 1.0
    stamp_ns: int | None = None


@dataclass(frozen=True)
class Command:
    """A velocity command: linear (m/s) and angular (rad/s)."""

    linear: float
    angular: float
    stamp_ns: int | None = None


@dataclass(frozen=True)
class Observation:
    """Everything at one tick. ``scans`` follow the manifest's scanner order; ``extra`` holds any other scalar
    feature the protocol names. ``t_ns`` is now; with it, inputs older than the manifest's limits are
    stale."""

    scans: Sequence[Scan | None]
    gaze: Gaze | None
    user: Command | None
    t_ns: int | None = None
    extra: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Prediction:
    """The command to send. ``fallback`` says why the driver's command was passed through (``None`` when the
    policy's own prediction is used); ``std`` is the GP's latent standard deviation per target, where known:
    exact, or, where the artifact sets an uncertainty limit, an upper bound that decides the limit as the exact
    one does (never below it)."""

    linear: float
    angular: float
    targets: dict[str, float]
    std: dict[str, float] | None
    fallback: str | None
    clamped: bool = False
    #: The model's own output per target (unclamped) wherever the inputs were usable, also where the
    #: uncertainty fallback then passed the driver's command through: what the sweep scores. ``None`` where no
    #: feature vector could be built.
    model: dict[str, float] | None = None

    @property
    def assisted(self) -> bool:
        return self.fallback is None

    def as_array(self) -> npt.NDArray[np.float64]:
        return np.array([self.linear, self.angular])
