"""The 2016 one-shot experiment's shared control: haptic negotiation and the remote assistant.

:class:`HapticNegotiation` is the paper's model (section III-B, Fig. 2), per axis (linear, angular):

- the user's and the assistant's interaction points HIP 1 and HIP 2 are tied to the negotiated point NIP by
  spring-dampers of zero rest length (``kp``, ``kd_hn``), and the NIP to the origin (``kp``, ``kd_no``);
- each hand pulls its device towards where its owner wants it (stiffness ``hand_k``, damping ``hand_d``); the
  assistant's hand, when she does not intervene, only rests on her device (damping ``released_d``), so it
  follows the NIP;
- positions are in velocity units and the joint command is ``JOINT_GAIN * NIP`` with ``JOINT_GAIN = (kp +
  kp) / kp = 2``, so a user driving alone (the assistant released: NIP = HIP 1 / 2 at rest) commands what she
  wants; each hand's target is scaled so that, alone, its device settles where its owner wants it.

The linear system is integrated exactly (zero-order hold, ``scipy.linalg.expm``) at the physics step, one
matrix per assistant mode. The logged commands are the devices' positions: ``/user/cmd_vel`` HIP 1,
``/assist/cmd_vel`` HIP 2, ``/cmd_vel`` the NIP's command after the safety layer.

:class:`SharedAssistant` is the remote assistant: she sees the scans and the user's command ``delay`` late and
intervenes when she sees fit (the paper: "to steer the wheelchair from obstacles or to increase the pace"):
near an obstacle (merged scan closer than ``near_range``) she slows the chair and steers away (the
demonstrator's ``avoid`` term); when the user dawdles (below ``slow_share * pace`` for ``slow_for``) she pushes
for ``pace``; each intervention lasts at least ``hold``. Otherwise she releases her device (``command`` returns
NaN). Her commands carry AR(1) noise.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy.linalg import expm

from ladpipe.arrays import F64
from ladpipe.runtime.features import ScannerGeometry, invert, merge_scans
from ladpipe.sim.assistant import Observation, avoid_term
from ladpipe.sim.config import DemonstratorConfig, OneShotConfig, SharedControlConfig

__all__ = ["JOINT_GAIN", "HapticNegotiation", "SharedAssistant"]

#: Joint command per unit of NIP position: (K_p,hn + K_p,no) / K_p,hn with the paper's equal gains.
JOINT_GAIN = 2.0


class HapticNegotiation:
    """Two devices and the negotiated point, both axes; call :meth:`step` once per physics step."""

    def __init__(self, cfg: SharedControlConfig, dt: float) -> None:
        self.cfg = cfg
        self.dt = dt
        self.state = np.zeros((6, 2))  # rows: x1, v1, x2, v2, xn, vn; columns: linear, angular
        # A hand alone settles its device at target * hand_k / (hand_k + kp * kp / (kp + kp)).
        self.target_gain = (cfg.hand_k + cfg.kp / 2.0) / cfg.hand_k
        self._mats = {engaged: self._discrete(engaged) for engaged in (False, True)}

    def _discrete(self, engaged: bool) -> tuple[F64, F64]:
        c = self.cfg
        k2, d2 = (c.hand_k, c.hand_d) if engaged else (0.0, c.released_d)
        md, mn, kp, kd = c.device_mass, c.nip_mass, c.kp, c.kd_hn
        a = np.zeros((8, 8))
        a[0, 1] = a[2, 3] = a[4, 5] = 1.0
        a[1, :6] = [-(c.hand_k + kp) / md, -(c.hand_d + kd) / md, 0, 0, kp / md, kd / md]
        a[3, :6] = [0, 0, -(k2 + kp) / md, -(d2 + kd) / md, kp / md, kd / md]
        a[5, :6] = [kp / mn, kd / mn, kp / mn, kd / mn, -(3 * kp) / mn, -(2 * kd + c.kd_no) / mn]
        a[1, 6] = c.hand_k / md  # inputs: the two hands' targets
        a[3, 7] = k2 / md
        e = expm(a * self.dt)
        return np.asarray(e[:6, :6]), np.asarray(e[:6, 6:])

    def step(
        self, user: tuple[float, float], assist: tuple[float, float] | None
    ) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        """Advance one step: the user's wanted ``(lin, ang)``, the assistant's (``None``: released).

        Returns the user's device (HIP 1), the assistant's device (HIP 2) and the joint command, as ``(lin,
        ang)`` each.
        """
        engaged = assist is not None
        ad, bd = self._mats[engaged]
        u = np.array([user, assist if assist is not None else (0.0, 0.0)], dtype=np.float64) * self.target_gain
        self.state = ad @ self.state + bd @ u
        s = self.state
        return (
            (float(s[0, 0]), float(s[0, 1])),
            (float(s[2, 0]), float(s[2, 1])),
            (JOINT_GAIN * float(s[4, 0]), JOINT_GAIN * float(s[4, 1])),
        )


class SharedAssistant:
    """The remote assistant of the 2016 experiment (an :class:`~ladpipe.sim.assistant.Assistant`)."""

    def __init__(
        self,
        cfg: OneShotConfig,
        avoid: DemonstratorConfig,
        geometry: list[ScannerGeometry],
        rate_hz: float,
        rng: np.random.Generator,
    ) -> None:
        self.cfg = cfg
        self.avoid_cfg = avoid
        self.delay = cfg.delay
        self.geometry = geometry
        self.dt = 1.0 / rate_hz
        self.rng = rng
        self._a = math.exp(-self.dt / cfg.noise_tau) if cfg.noise_tau > 0 else 0.0
        self._innov = cfg.noise_std * math.sqrt(1.0 - self._a * self._a)
        self._noise = np.zeros(2)
        self._t = 0.0
        self._until = -1.0
        self._why = ""
        self._slow_since: float | None = None
        self._key: tuple[int, ...] = ()
        self._scene = (math.inf, 0.0)
        self.engaged_steps = 0

    def scene(self, scans: tuple[npt.NDArray[np.float32] | None, ...]) -> tuple[float, float]:
        """Nearest merged return (m) and the ``avoid`` term of the scans (cached per reading)."""
        key = tuple(id(s) for s in scans)
        if key != self._key:
            if any(s is None for s in scans):
                self._scene = (math.inf, 0.0)
            else:
                merged = merge_scans([np.asarray(s) for s in scans if s is not None], self.geometry)
                avoid = float(avoid_term(invert(merged)[None, :], self.avoid_cfg)[0])
                self._scene = (float(np.min(merged)), avoid)
            self._key = key
        return self._scene

    def command(self, observation: Observation) -> tuple[float, float]:
        cfg = self.cfg
        t = self._t
        self._t += self.dt
        nearest, avoid = self.scene(observation.scans)
        if self._innov > 0:
            self._noise = self._a * self._noise + self.rng.normal(0.0, self._innov, 2)
        slow = observation.user_lin < cfg.slow_share * cfg.pace
        self._slow_since = (self._slow_since if self._slow_since is not None else t) if slow else None
        if nearest < cfg.near_range:
            self._until, self._why = t + cfg.hold, "obstacle"
        elif self._slow_since is not None and t - self._slow_since >= cfg.slow_for and t >= self._until:
            self._until, self._why = t + cfg.hold, "pace"
        if t >= self._until:
            return math.nan, math.nan
        self.engaged_steps += 1
        if self._why == "obstacle":
            lin, ang = cfg.slow_near, observation.user_ang + cfg.k_avoid * avoid
        else:
            lin, ang = cfg.pace, observation.user_ang
        return lin + float(self._noise[0]), ang + float(self._noise[1])
