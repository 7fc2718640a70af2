"""The 2016 one-shot experiment's plan: 12 laps of the ``lab`` loop under haptic shared control.

One session per lap (``lap-01`` ... ``lap-12``; sessions.yaml key ``lap`` 1..12, ``track`` ``loop``): lap 1 is
practice, lap 2 the one-shot demonstration (role ``train``), laps 3 to 12 the estimation trials (``test``).
Each lap starts at checkpoint 1 and visits checkpoints 2, 3 and 1 (about 21 m). The chair publishes at the
paper's 20 Hz (commands, odometry, scans), has no gaze estimator and no help button; the assistant shares
control continuously through :class:`~ladpipe.sim.shared.HapticNegotiation`. The subject has no disability
but is new to the haptic joystick (slower).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ladpipe.sim.assistant import Assistant, Observation, OnboardAssistant
from ladpipe.sim.config import SimConfig
from ladpipe.sim.course import load_course
from ladpipe.sim.engine import SessionSpec, Trace, run_session
from ladpipe.sim.scanner import ScannerArray
from ladpipe.sim.shared import HapticNegotiation, SharedAssistant

__all__ = ["OMITTED_TOPICS", "ReleasedAssistant", "lap_role", "one_shot_config", "plan_laps", "run_lap"]

#: Topics the 2016 chair does not have.
OMITTED_TOPICS = ("/gaze", "/help_button")


def one_shot_config(cfg: SimConfig) -> SimConfig:
    """``cfg`` with the 2016 rates and subject."""
    rate = cfg.one_shot.rate
    return dataclasses.replace(
        cfg,
        rates=dataclasses.replace(cfg.rates, physics=rate, scan=rate),
        driver=dataclasses.replace(cfg.driver, cruise=cfg.one_shot.driver_cruise, right_gain=1.0, right_delay=0.0),
    )


def lap_role(lap: int) -> str:
    """practice (lap 1), train (lap 2, the one-shot demonstration) or test (laps 3..)."""
    return "practice" if lap == 1 else "train" if lap == 2 else "test"


def plan_laps(seed: int, cfg: SimConfig) -> list[SessionSpec]:
    """One session spec per lap, back to back on the chair clock."""
    oc = cfg.one_shot
    goals = load_course(oc.course).tracks["loop"]
    out: list[SessionSpec] = []
    t_ns = cfg.clock.start_ns
    for lap in range(1, oc.laps + 1):
        out.append(SessionSpec(f"lap-{lap:02d}", oc.course, oc.lap_timeout_s, goals, False, t_ns, seed, lap - 1))
        t_ns += round((oc.lap_timeout_s + cfg.clock.session_gap_s) * 1e9)
    return out


class ReleasedAssistant:
    """The ``nohelp`` condition: an assistant whose hand never leaves her device released (it follows the
    negotiated point), so the user drives alone."""

    delay = 0.0

    def command(self, observation: Observation) -> tuple[float, float]:
        return math.nan, math.nan


def run_lap(
    spec: SessionSpec, cfg: SimConfig, *, condition: str = "demonstrator", onboard: OnboardAssistant | None = None
) -> Trace:
    """Simulate one lap (``cfg`` as from :func:`one_shot_config`) under shared control.

    ``condition``: ``demonstrator`` (the remote assistant of :class:`SharedAssistant`), ``nohelp`` (her device
    released throughout) or ``policy`` (``onboard``, a learned policy through ``ladpipe.runtime``, on her
    device at its grid ticks; ``/assist/cmd_vel`` is then absent and ``/policy/cmd_vel`` logged). The driver's
    random streams depend only on ``spec``, so the three conditions of a lap face the same driver.
    """
    if (condition == "policy") != (onboard is not None):
        raise ValueError("condition 'policy' needs an onboard assistant, and only it")
    scanners = ScannerArray(cfg.scanner, cfg.chair)
    entropy = [spec.seed, spec.index, 2016] + ([spec.repeat] if spec.repeat else [])
    assistant: Assistant | None = None
    if condition == "demonstrator":
        rng = np.random.default_rng(entropy)
        assistant = SharedAssistant(cfg.one_shot, cfg.demonstrator, scanners.geometries(), cfg.rates.physics, rng)
    elif condition == "nohelp":
        assistant = ReleasedAssistant()
    elif condition != "policy":
        raise ValueError(f"unknown condition {condition!r}")
    negotiation = HapticNegotiation(cfg.shared, 1.0 / cfg.rates.physics)
    trace = run_session(
        spec, load_course(spec.course), cfg, assistant=assistant, onboard=onboard, negotiation=negotiation
    )
    trace.omit = OMITTED_TOPICS
    helped = condition == "demonstrator"
    trace.truth.update(
        protocol="one-shot-2016",
        noise_std=cfg.one_shot.noise_std if helped else None,
        noise_tau_s=cfg.one_shot.noise_tau if helped else None,
        demonstrator_delay_s=cfg.one_shot.delay if helped else None,
        help_share=None,
        gaze_failure_share=None,
    )
    return trace
