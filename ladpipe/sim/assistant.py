"""The assistant: the demonstrator's function ``f(u, x)`` and the pluggable :class:`Assistant` interface.

The demonstrator sees only what the chair senses (the three scans, the driver's joystick command and the gaze
estimate) and answers with a velocity command. Its angular command is ``y = f(u, x) + noise`` with

``f = A * tanh((k_user * unattenuate(user_ang) + k_gaze * g * tanh(gaze_yaw / g) + k_avoid * avoid(s)) / A)``

where

- ``unattenuate(w) = w`` for left turns (``w >= 0``) and ``w / right_gain`` for right turns: the demonstrator
  knows the driver's disability and restores the right turns the driver cannot make;
- ``gaze_yaw`` is the latest valid gaze yaw (rad, chair frame) no older than ``gaze_max_age``; without one the
  term is 0; ``g`` is ``gaze_scale``: the pull towards where the driver looks saturates smoothly;
- ``s`` is the merged, inverted scan (``ladpipe.runtime.features.merge_scans`` then ``invert``: 360 bins,
  ``1/r``, 0 where no return) and ``avoid(s) = -sum_i relu(s_i - 1/avoid_range)^2 sin(a_i) relu(cos(a_i)) da``
  over the bin angles ``a_i``: obstacles ahead-left push right and vice versa, nearer ones harder;
- ``A`` is ``max_ang``, a smooth saturation.

The linear command is the driver's (the paper bypasses it). The demonstrator acts on inputs logged at least
``delay`` seconds before it publishes, and its noise is AR(1) with std ``noise_std`` and correlation time
``noise_tau``. All constants are in :class:`ladpipe.sim.config.DemonstratorConfig`; ``demonstrator_function``
evaluates ``f`` on rows of logged or synced data, so tests (and the learning stage) can recover it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from ladpipe.arrays import F64
from ladpipe.runtime.features import ScannerGeometry, bin_angles, invert, merge_scans
from ladpipe.sim.config import DemonstratorConfig

__all__ = [
    "Assistant",
    "ChairView",
    "Demonstrator",
    "Observation",
    "OnboardAssistant",
    "OnboardCommand",
    "avoid_term",
    "demonstrator_function",
]


@dataclass(frozen=True)
class Observation:
    """What the chair senses, as the assistant receives it.

    ``scans``: the latest reading of each scanner (float32 ranges as published, or ``None`` before the first);
    ``gaze_yaw``: latest valid, fresh gaze yaw (rad) or NaN; ``user_lin``/``user_ang``: the driver's command.
    """

    scans: tuple[npt.NDArray[np.float32] | None, ...]
    gaze_yaw: float
    user_lin: float
    user_ang: float


class Assistant(Protocol):
    """Turns an :class:`Observation` into ``(lin, ang)``: the demonstrator or a learned policy."""

    #: How long after its inputs were logged the assistant acts (s).
    delay: float

    def command(self, observation: Observation) -> tuple[float, float]: ...


@dataclass(frozen=True)
class ChairView:
    """What the chair's own sensors hold at a grid tick ``t_ns`` (chair clock): the latest message received
    on each stream by then, with its log time.

    ``scans``: per scanner ``(log_ns, ranges)`` as published (float32, NaN/Inf kept) or ``None`` before the
    first; ``gaze``: ``(log_ns, yaw, valid, confidence)`` of the latest estimate (even an invalid one) or
    ``None``; ``user``: ``(log_ns, lin, ang)`` of the latest joystick command (under the 2016 shared control:
    the user's device, HIP 1) or ``None``; ``joint``: ``(log_ns, lin, ang)`` of the latest joint command
    (``/cmd_vel``, after the safety layer) or ``None``.
    """

    t_ns: int
    scans: tuple[tuple[int, npt.NDArray[np.float32]] | None, ...]
    gaze: tuple[int, float, bool, float] | None
    user: tuple[int, float, float] | None
    joint: tuple[int, float, float] | None = None


@dataclass(frozen=True)
class OnboardCommand:
    """An on-board assistant's answer at a tick.

    ``lin``/``ang``: what drives the chair on that axis while help is pressed, ``None`` for the driver's
    live command (a bypassed axis, or a fallback); ``published``: the ``(lin, ang)`` the assistant sends (the
    ``/policy/cmd_vel`` message); ``fallback``: why the driver's command was passed through, else ``None``.
    """

    lin: float | None
    ang: float | None
    published: tuple[float, float]
    fallback: str | None = None
    clamped: bool = False


class OnboardAssistant(Protocol):
    """An assistant that runs on the chair at a grid rate (a learned policy): see ``ladpipe.sim.policy``."""

    #: Grid rate (Hz): one :meth:`tick` per period, on the absolute chair-clock grid.
    rate_hz: float
    #: Time from a tick to its command being sent and applied (s).
    latency_s: float

    def tick(self, view: ChairView) -> OnboardCommand: ...


def demonstrator_function(
    scan_inv: npt.ArrayLike,
    gaze_yaw: npt.ArrayLike,
    user_ang: npt.ArrayLike,
    cfg: DemonstratorConfig | None = None,
) -> F64:
    """Noise-free ``f``: angular assistance (rad/s) for rows of inverted 360-bin scans, gaze yaw and user
    angular.

    ``scan_inv`` is ``(n, beams)`` (or one ``(beams,)`` row); NaN gaze means no usable gaze (term 0). Returns
    ``(n,)``.
    """
    cfg = cfg or DemonstratorConfig()
    s = np.atleast_2d(np.asarray(scan_inv, dtype=np.float64))
    return np.asarray(
        _combine(
            avoid_term(s, cfg),
            np.asarray(gaze_yaw, dtype=np.float64),
            np.asarray(user_ang, dtype=np.float64),
            cfg,
        ),
        dtype=np.float64,
    ).reshape(-1)


def avoid_term(scan_inv: npt.ArrayLike, cfg: DemonstratorConfig) -> F64:
    """``avoid(s)`` for rows of inverted scans: ``(n, beams) -> (n,)``."""
    s = np.atleast_2d(np.asarray(scan_inv, dtype=np.float64))
    ang = bin_angles(s.shape[1])
    weight = np.sin(ang) * np.maximum(np.cos(ang), 0.0) * (2.0 * np.pi / s.shape[1])
    near = np.maximum(s - 1.0 / cfg.avoid_range, 0.0)
    return np.asarray(-(near * near) @ weight, dtype=np.float64)


def _combine(avoid: F64 | float, gaze_yaw: F64 | float, user_ang: F64 | float, cfg: DemonstratorConfig) -> F64 | float:
    """The rest of ``f`` (works on arrays and on plain floats)."""
    unatt = np.where(np.less(user_ang, 0.0), np.divide(user_ang, cfg.right_gain), user_ang)
    finite = np.isfinite(gaze_yaw)
    gaze = np.where(finite, cfg.gaze_scale * np.tanh(np.where(finite, gaze_yaw, 0.0) / cfg.gaze_scale), 0.0)
    z = cfg.k_user * unatt + cfg.k_gaze * gaze + cfg.k_avoid * np.asarray(avoid)
    out: F64 | float = cfg.max_ang * np.tanh(z / cfg.max_ang)
    return out


class Demonstrator:
    """The simulated remote demonstrator: ``f`` from the merged scans plus AR(1) noise."""

    def __init__(
        self,
        cfg: DemonstratorConfig,
        geometry: list[ScannerGeometry],
        rate_hz: float,
        rng: np.random.Generator,
        beams: int = 360,
    ) -> None:
        self.cfg = cfg
        self.delay = cfg.delay
        self.geometry = geometry
        self.beams = beams
        self.rng = rng
        self._a = math.exp(-1.0 / (rate_hz * cfg.noise_tau)) if cfg.noise_tau > 0 else 0.0
        self._innov = cfg.noise_std * math.sqrt(1.0 - self._a * self._a)
        self._noise = float(rng.normal(0.0, cfg.noise_std)) if cfg.noise_std > 0 else 0.0
        self._cache_key: tuple[int, ...] = ()
        self._cache_avoid = 0.0

    def avoid(self, scans: tuple[npt.NDArray[np.float32] | None, ...]) -> float:
        """``avoid(s)`` of the merged inverted scan (0 until every scanner has reported), cached."""
        key = tuple(id(s) for s in scans)
        if key != self._cache_key:
            if any(s is None for s in scans):
                self._cache_avoid = 0.0
            else:
                ranges = [np.asarray(s) for s in scans if s is not None]
                merged = invert(merge_scans(ranges, self.geometry, self.beams))
                self._cache_avoid = float(avoid_term(merged[None, :], self.cfg)[0])
            self._cache_key = key
        return self._cache_avoid

    def command(self, observation: Observation) -> tuple[float, float]:
        f = float(_combine(self.avoid(observation.scans), observation.gaze_yaw, observation.user_ang, self.cfg))
        if self._innov > 0:
            self._noise = self._a * self._noise + float(self.rng.normal(0.0, self._innov))
        return observation.user_lin, f + self._noise
