"""The driver's gaze estimate (RT-GENE-like webcam estimator): where the driver looks, with realistic
failures.

The driver looks at the path look-ahead point on the way to the intended goal. The estimator publishes at
camera
rate with frame jitter and Gaussian yaw/pitch noise. Failures (the face lost) alternate with good spells: a
failure lasts ``U(fail_min, fail_max)`` seconds, good spells are exponential with the mean that makes failures
``fail_share`` of the time; a failure is either missing messages or ``valid=false`` messages with NaN angles
and
zero confidence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ladpipe.sim.config import GazeConfig

__all__ = ["FailureSchedule", "GazeSample", "gaze_sample", "make_failures"]


@dataclass(frozen=True)
class FailureSchedule:
    """Failure intervals ``[start, end)`` in seconds from session start, and whether each drops messages."""

    starts: tuple[float, ...]
    ends: tuple[float, ...]
    missing: tuple[bool, ...]

    def state(self, t: float) -> int:
        """0 good, 1 failure as missing messages, 2 failure as invalid messages."""
        for s, e, m in zip(self.starts, self.ends, self.missing, strict=True):
            if s <= t < e:
                return 1 if m else 2
            if s > t:
                break
        return 0

    def share(self, duration: float) -> float:
        total = sum(min(e, duration) - s for s, e in zip(self.starts, self.ends, strict=True) if s < duration)
        return total / duration if duration > 0 else 0.0


def make_failures(cfg: GazeConfig, duration: float, rng: np.random.Generator) -> FailureSchedule:
    """Draw the session's failure intervals."""
    mean_fail = 0.5 * (cfg.fail_min + cfg.fail_max)
    mean_good = mean_fail * (1.0 - cfg.fail_share) / cfg.fail_share
    starts: list[float] = []
    ends: list[float] = []
    missing: list[bool] = []
    t = float(rng.exponential(mean_good))
    while t < duration:
        length = float(rng.uniform(cfg.fail_min, cfg.fail_max))
        starts.append(t)
        ends.append(t + length)
        missing.append(bool(rng.random() < cfg.fail_missing_prob))
        t += length + float(rng.exponential(mean_good))
    return FailureSchedule(tuple(starts), tuple(ends), tuple(missing))


@dataclass(frozen=True)
class GazeSample:
    yaw: float
    pitch: float
    confidence: float
    valid: bool


def gaze_sample(cfg: GazeConfig, true_yaw: float, state: int, rng: np.random.Generator) -> GazeSample:
    """One estimator output for a true gaze yaw (rad, chair frame) in failure ``state`` (0 good)."""
    if state:
        return GazeSample(math.nan, math.nan, 0.0, False)
    yaw = max(-cfg.max_yaw, min(cfg.max_yaw, true_yaw)) + float(rng.normal(0.0, cfg.yaw_std))
    pitch = cfg.pitch_mean + float(rng.normal(0.0, cfg.pitch_std))
    conf = float(np.clip(rng.normal(cfg.confidence_mean, 0.07), 0.3, 1.0))
    return GazeSample(yaw, pitch, conf, True)
