"""The simulated driver: drives to goals with a right-turn disability and tremor, and asks for help.

Intention: steer at the planner's look-ahead point (``k_ang`` times the heading error, capped), go at
``cruise``
scaled down by the heading error and near the goal. Disability (as in the paper, a joystick that resists right
turns): the right-turn part of the intended angular command is multiplied by ``right_gain`` and delayed by
``right_delay``; left turns pass unchanged. Tremor: a ``tremor_hz`` sinusoid plus coloured noise on both axes.
The help button (only where help is available) is pressed when a hard right turn is intended or the nearest
obstacle is close, after ``help_react``, held at least ``help_min_hold`` and released ``help_release`` after
the
need has gone. A driver that makes no progress for ``stuck_time`` backs up for ``backup_time``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from ladpipe.sim.config import ChairConfig, DriverConfig
from ladpipe.sim.planner import Planner

__all__ = ["Driver", "DriverOutput", "wrap"]


def wrap(a: float) -> float:
    """Angle wrapped to ``[-pi, pi)``."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class DriverOutput:
    lin: float
    ang: float
    help: bool
    intended_ang: float
    look_x: float
    look_y: float
    goal: int
    done: bool


class Driver:
    """Stateful driver model; call :meth:`step` once per physics step."""

    def __init__(  # noqa: PLR0917 (one call site, the engine)
        self,
        cfg: DriverConfig,
        chair: ChairConfig,
        planner: Planner,
        goals: Iterator[int],
        help_allowed: bool,
        rng: np.random.Generator,
        dt: float,
    ) -> None:
        self.cfg, self.chair, self.planner = cfg, chair, planner
        self.goals = goals
        self.help_allowed = help_allowed
        self.rng = rng
        self.dt = dt
        self.goal: int | None = next(goals, None)
        self.reached: list[tuple[float, int]] = []
        n_delay = max(1, round(cfg.right_delay / dt))
        self._right: deque[float] = deque([0.0] * n_delay, maxlen=n_delay)
        self._phase = float(rng.uniform(0.0, 2.0 * math.pi))
        self._jit_a = math.exp(-dt / cfg.jitter_tau)
        self._jit = 0.0
        self._help = False
        self._need_since: float | None = None
        self._press_at = 0.0
        self._clear_since: float | None = None
        self._best_cost = math.inf
        self._best_t = 0.0
        self._backup_until = -1.0

    def _next_goal(self, t: float) -> None:
        assert self.goal is not None
        self.reached.append((t, self.goal))
        self.goal = next(self.goals, None)
        self._best_cost, self._best_t = math.inf, t

    def step(self, t: float, x: float, y: float, yaw: float, near_clearance: float) -> DriverOutput:
        cfg = self.cfg
        if self.goal is not None:
            gx, gy = self.planner.course.goal(self.goal)
            if math.hypot(gx - x, gy - y) < cfg.goal_radius:
                self._next_goal(t)
        if self.goal is None:
            return DriverOutput(0.0, 0.0, False, 0.0, x, y, -1, True)
        goal = self.goal
        gx, gy = self.planner.course.goal(goal)
        lx, ly = self.planner.lookahead(goal, x, y, cfg.lookahead)
        err = wrap(math.atan2(ly - y, lx - x) - yaw)
        w_int = max(-cfg.max_ang, min(cfg.max_ang, cfg.k_ang * err))
        dist = math.hypot(gx - x, gy - y)
        v_int = cfg.cruise * max(math.cos(err), 0.0) ** 2 * min(1.0, max(0.35, dist / cfg.slow_radius))
        if abs(err) > 1.2:
            v_int = 0.0
        # Progress watch: back up when stuck against something.
        cost = self.planner.path_cost(goal, x, y)
        if cost < self._best_cost - 0.1:
            self._best_cost, self._best_t = cost, t
        elif t - self._best_t > cfg.stuck_time and t > self._backup_until:
            self._backup_until = t + cfg.backup_time
            self._best_t = t + cfg.backup_time
        if t < self._backup_until:
            v_int, w_int = -0.25, 0.5 * w_int
        # Disability: right turns attenuated and delayed.
        self._right.append(min(w_int, 0.0))
        w_user = max(w_int, 0.0) + cfg.right_gain * self._right[0]
        # Tremor and hand noise.
        self._jit = self._jit_a * self._jit + float(self.rng.normal(0.0, cfg.jitter_ang)) * math.sqrt(
            1.0 - self._jit_a * self._jit_a
        )
        trem = math.sin(2.0 * math.pi * cfg.tremor_hz * t + self._phase)
        w_user += cfg.tremor_ang * trem + self._jit
        v_user = v_int + cfg.tremor_lin * math.sin(2.0 * math.pi * cfg.tremor_hz * t + self._phase + 1.3)
        v_user = max(-self.chair.max_lin, min(self.chair.max_lin, v_user))
        w_user = max(-self.chair.max_ang, min(self.chair.max_ang, w_user))
        return DriverOutput(v_user, w_user, self._help_button(t, w_int, near_clearance), w_int, lx, ly, goal, False)

    def _help_button(self, t: float, w_int: float, near: float) -> bool:
        cfg = self.cfg
        if not self.help_allowed:
            return False
        need = w_int < -cfg.help_right or near < cfg.help_tight
        if not self._help:
            if need:
                self._need_since = t if self._need_since is None else self._need_since
                if t - self._need_since >= cfg.help_react:
                    self._help, self._press_at, self._clear_since = True, t, None
            else:
                self._need_since = None
        elif need:
            self._clear_since = None
        else:
            self._clear_since = t if self._clear_since is None else self._clear_since
            if t - self._press_at >= cfg.help_min_hold and t - self._clear_since >= cfg.help_release:
                self._help, self._need_since = False, None
        return self._help
