"""One session of the experiment, step by step: physics, sensors, driver, demonstrator, safety, clocks.

``run_session`` returns a :class:`Trace` of every stream with its times as int nanoseconds on the chair's
clock
(log time), plus the ground truth. The physics runs at ``rates.physics``; the scanners sweep every
``physics / scan`` steps at the step's pose, their stamps staggered by ``scan_stagger`` (unsynchronised
drivers); gaze frames fall between steps at camera rate.

An on-board assistant (a learned policy through ``ladpipe.runtime``, see :class:`OnboardAssistant`) ticks at
its grid rate on what the chair's own sensors received by the tick (scans and gaze by log time, the joystick),
publishes on ``/policy/cmd_vel`` (chair clock) ``latency_s`` after the tick, and while help is pressed its
command replaces the driver's on the axes it drives, held between ticks, through the same safety layer.

The truth also counts safety stops (the safety layer halting a moving command, rising edges) and collisions
(the physics refusing a move into a wall, rising edges); the trace keeps both states per step, which the chair
publishes (``/safety_stop``, ``/bumper``) as a real chair's safety layer and bumper would.

Clocks. Log time is the chair's clock. Chair-local messages are stamped at acquisition (scans, odometry, gaze
at
capture; gaze is logged ``gaze_latency`` later). The demonstrator's messages carry the remote PC's clock,
``stamp = t + offset + drift * (t - session start)``, and are logged ``assist_latency`` after sending.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from ladpipe.arrays import F32, F64, I64
from ladpipe.sim.assistant import (
    Assistant,
    ChairView,
    Demonstrator,
    Observation,
    OnboardAssistant,
    OnboardCommand,
)
from ladpipe.sim.config import SimConfig
from ladpipe.sim.course import Course
from ladpipe.sim.driver import Driver
from ladpipe.sim.gaze import gaze_sample, make_failures
from ladpipe.sim.planner import Planner
from ladpipe.sim.reaction import delay_at, wander
from ladpipe.sim.safety import Clearance, clearance, safe_command
from ladpipe.sim.scanner import ScannerArray
from ladpipe.sim.shared import HapticNegotiation

__all__ = ["SessionSpec", "Trace", "run_session"]


@dataclass(frozen=True)
class SessionSpec:
    """What to simulate: course, length cap, goal list, whether help exists, clock and seed."""

    id: str
    course: str
    duration_s: float
    goals: tuple[int, ...] | None  #: finite track; ``None`` = endless random goals
    help_allowed: bool
    start_ns: int
    seed: int
    index: int
    #: Repetition of the same session with fresh noise (0: the original; its random streams are unchanged).
    repeat: int = 0


@dataclass
class Trace:
    """Every stream of one session, times in int ns on the chair clock (``*_log`` = log time)."""

    spec: SessionSpec
    step_ns: I64
    scan_ns: list[I64]
    scan_ranges: list[F32]
    gaze_stamp: I64
    gaze_log: I64
    gaze_yaw: F32
    gaze_pitch: F32
    gaze_conf: F32
    gaze_valid: npt.NDArray[np.bool_]
    user: F64  #: (N, 2) lin, ang
    intended_ang: F64  #: (N,) the driver's intention before the disability
    help: npt.NDArray[np.bool_]  #: (N,) button state at each step
    help_ns: I64
    help_val: npt.NDArray[np.bool_]
    assist_log: I64
    assist_stamp: I64
    assist: F64  #: (M, 2)
    joint: F64  #: (N, 2)
    pose: F64  #: (N, 3) x, y, yaw at each step
    twist: F64  #: (N, 2) measured v, w (odometry)
    reached: list[tuple[int, int]]
    truth: dict[str, Any] = field(default_factory=dict)
    #: The on-board policy's published commands (``/policy/cmd_vel``): log time, stamp (its tick), (K, 2).
    policy_log: I64 = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    policy_stamp: I64 = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    policy_cmd: F64 = field(default_factory=lambda: np.zeros((0, 2)))
    #: Per policy tick: why the runtime fell back ("" when its prediction was used).
    policy_fallback: list[str] = field(default_factory=list)
    #: Topics this session does not publish (the 2016 chair has no gaze estimator and no help button).
    omit: tuple[str, ...] = ()
    #: (N,) per step: the safety layer halted a moving command; the footprint touched a wall (the bumper).
    safety_stop: npt.NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))
    contact: npt.NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))


def _goal_iter(spec: SessionSpec, course: Course, rng: np.random.Generator) -> Iterator[int]:
    if spec.goals is not None:
        yield from spec.goals
        return
    numbers = sorted(course.goals)
    last = -1
    while True:
        g = int(rng.choice([n for n in numbers if n != last]))
        last = g
        yield g


def _seed_entropy(spec: SessionSpec) -> list[int]:
    return [spec.seed, spec.index] if spec.repeat == 0 else [spec.seed, spec.index, spec.repeat]


def _onboard_target(held: OnboardCommand | None, user_lin: float, user_ang: float) -> tuple[float, float]:
    """Where the on-board assistant puts the assistant's device under shared control: its command on the axes
    it drives, the user's wish on the others; released (NaN) before its first tick and on a fallback."""
    if held is None or held.fallback is not None or (held.lin is None and held.ang is None):
        return math.nan, math.nan
    return (user_lin if held.lin is None else held.lin, user_ang if held.ang is None else held.ang)


def run_session(
    spec: SessionSpec,
    course: Course,
    cfg: SimConfig,
    *,
    assistant: Assistant | None = None,
    onboard: OnboardAssistant | None = None,
    negotiation: HapticNegotiation | None = None,
) -> Trace:
    """Simulate one session; ``assistant`` defaults to the demonstrator (``None`` and no help: absent).

    With ``onboard`` (help allowed) the on-board policy assists instead and no demonstrator is present.
    With ``negotiation`` (the 2016 shared control) there is no help button: the devices' positions are logged
    and the negotiated point drives the chair (NaN from the assistant: her hand released); the assistant is
    ``assistant`` (the demonstrator by default) or, with ``onboard``, the policy on her device at its ticks.
    """
    ss = np.random.SeedSequence(_seed_entropy(spec))
    r_goal, r_drv, r_scan, r_gaze, r_dem, r_clock, r_odom, r_wander = (
        np.random.default_rng(s) for s in ss.spawn(8)
    )
    rates, ch = cfg.rates, cfg.chair
    dt = 1.0 / rates.physics
    dt_ns = round(1e9 * dt)
    n_steps = round(spec.duration_s * rates.physics)
    scanners = ScannerArray(cfg.scanner, ch)
    planner = Planner(course, ch, cfg.driver)
    driver = Driver(cfg.driver, ch, planner, _goal_iter(spec, course, r_goal), spec.help_allowed, r_drv, dt)
    present = (spec.help_allowed or negotiation is not None) and onboard is None
    # the default demonstrator's delay may wander (``ladpipe.sim.reaction``); a given assistant keeps its own
    wandering = wander(cfg.demonstrator, spec.start_ns, r_wander) if present and assistant is None else None
    if present and assistant is None:
        assistant = Demonstrator(cfg.demonstrator, scanners.geometries(), rates.physics, r_dem)
    offset_ns = int(r_clock.uniform(-cfg.clock.offset_range_s, cfg.clock.offset_range_s) * 1e9)
    drift = float(r_clock.uniform(-cfg.clock.drift_range_ppm, cfg.clock.drift_range_ppm)) * 1e-6
    failures = make_failures(cfg.gaze, spec.duration_s, r_gaze)
    delay_ns = round((assistant.delay if assistant is not None else 0.0) * 1e9)
    max_age_ns = round(cfg.demonstrator.gaze_max_age * 1e9)
    gaze_lat_ns = round(rates.gaze_latency * 1e9)
    assist_lat_ns = round(rates.assist_latency * 1e9)

    n_sc = len(scanners.mounts)
    scan_every = max(1, round(rates.physics / rates.scan))
    help_every = max(1, round(rates.physics / rates.help))
    stagger_ns = round(rates.scan_stagger * 1e9)
    local_x, local_y = scanners.local_x, scanners.local_y
    cos_a, sin_a = np.cos(scanners.local_angles), np.sin(scanners.local_angles)
    latest: list[F32] = [np.full(cfg.scanner.n_beams, np.inf, np.float32) for _ in range(n_sc)]
    scan_ns: list[list[int]] = [[] for _ in range(n_sc)]
    scan_ranges: list[list[F32]] = [[] for _ in range(n_sc)]
    scan_ptr = [0] * n_sc  # demonstrator's view: scans logged <= cutoff
    clear = Clearance(math.inf, math.inf, math.inf)

    # Gaze frame capture times (ns from start), camera rate with jitter.
    n_frames = int(spec.duration_s * rates.gaze) + 1
    frame_t = (np.arange(n_frames) / rates.gaze + r_gaze.normal(0.0, rates.gaze_jitter, n_frames)).clip(0.0)
    frame_ns = np.sort(np.round(frame_t * 1e9).astype(np.int64))
    g_stamp: list[int] = []
    g_yaw: list[float] = []
    g_pitch: list[float] = []
    g_conf: list[float] = []
    g_valid: list[bool] = []
    g_ptr = 0
    frame_i = 0

    step_ns = spec.start_ns + dt_ns * np.arange(n_steps, dtype=np.int64)
    user = np.zeros((n_steps, 2))
    intended = np.zeros(n_steps)
    helpv = np.zeros(n_steps, dtype=bool)
    joint = np.zeros((n_steps, 2))
    pose = np.zeros((n_steps, 3))
    twist = np.zeros((n_steps, 2))
    a_log: list[int] = []
    a_stamp: list[int] = []
    a_cmd: list[tuple[float, float]] = []
    a_ptr = -1
    x, y, yaw = course.start
    v = w = 0.0
    last_k = n_steps
    # On-board policy: grid ticks on the chair clock, its own view pointers, the command in force.
    p_period = round(1e9 / onboard.rate_hz) if onboard is not None else 0
    p_lat = round(onboard.latency_s * 1e9) if onboard is not None else 0
    p_next = -(-spec.start_ns // p_period) * p_period if onboard is not None else 0
    p_scan = [0] * n_sc
    p_gaze = 0
    p_log: list[int] = []
    p_stamp: list[int] = []
    p_cmd: list[tuple[float, float]] = []
    p_fb: list[str] = []
    held: OnboardCommand | None = None
    p_reasons: dict[str, int] = {}
    p_help_ticks = p_clamped = 0
    stops = contacts = 0
    hips = np.zeros((n_steps, 2)) if negotiation is not None else np.zeros((0, 2))
    stop_state = np.zeros(n_steps, dtype=bool)
    contact_state = np.zeros(n_steps, dtype=bool)
    engaged = 0
    was_stopped = was_contact = False

    for k in range(n_steps):
        t_rel_ns = k * dt_ns
        t_ns = spec.start_ns + t_rel_ns
        t = t_rel_ns * 1e-9
        pose[k] = (x, y, yaw)
        # Scanners.
        if k % scan_every == 0:
            reading = scanners.scan(course, x, y, yaw, r_scan)
            for j in range(n_sc):
                latest[j] = reading[j]
                scan_ns[j].append(t_ns + j * stagger_ns)
                scan_ranges[j].append(reading[j])
            clear = clearance(reading, local_x, local_y, cos_a, sin_a, ch)
        # Driver.
        out = driver.step(t, x, y, yaw, clear.near)
        if out.done:
            last_k = k
            break
        # Gaze frames captured during this step.
        while frame_i < n_frames and frame_ns[frame_i] < t_rel_ns + dt_ns:
            ft = frame_ns[frame_i] * 1e-9
            state = failures.state(ft)
            if state != 1:
                true_yaw = math.atan2(out.look_y - y, out.look_x - x) - yaw
                gs = gaze_sample(cfg.gaze, (true_yaw + math.pi) % (2 * math.pi) - math.pi, state, r_gaze)
                g_stamp.append(spec.start_ns + int(frame_ns[frame_i]))
                g_yaw.append(gs.yaw)
                g_pitch.append(gs.pitch)
                g_conf.append(gs.confidence)
                g_valid.append(gs.valid)
            frame_i += 1
        user[k] = (out.lin, out.ang)
        intended[k] = out.intended_ang
        helpv[k] = out.help
        # Demonstrator: acts on what was logged at least `delay` ago.
        if assistant is not None:
            cutoff = t_ns - (delay_ns if wandering is None else round(float(delay_at(wandering, t_ns)) * 1e9))
            for j in range(n_sc):
                while scan_ptr[j] < len(scan_ns[j]) and scan_ns[j][scan_ptr[j]] <= cutoff:
                    scan_ptr[j] += 1
            while g_ptr < len(g_stamp) and g_stamp[g_ptr] + gaze_lat_ns <= cutoff:
                g_ptr += 1
            gaze = math.nan
            if g_ptr > 0 and g_valid[g_ptr - 1] and cutoff - (g_stamp[g_ptr - 1] + gaze_lat_ns) <= max_age_ns:
                gaze = g_yaw[g_ptr - 1]
            ku = (cutoff - spec.start_ns) // dt_ns
            u_lin, u_ang = (float(user[ku, 0]), float(user[ku, 1])) if ku >= 0 else (0.0, 0.0)
            obs = Observation(
                scans=tuple(scan_ranges[j][scan_ptr[j] - 1] if scan_ptr[j] > 0 else None for j in range(n_sc)),
                gaze_yaw=gaze,
                user_lin=u_lin,
                user_ang=u_ang,
            )
            cmd = assistant.command(obs)
            a_cmd.append(cmd)
            a_log.append(t_ns + assist_lat_ns)
            a_stamp.append(t_ns + offset_ns + round(drift * t_rel_ns))
            while a_ptr + 1 < len(a_log) and a_log[a_ptr + 1] <= t_ns:
                a_ptr += 1
        # On-board policy: every tick whose command is due by now, on what had arrived by the tick.
        while onboard is not None and p_next + p_lat <= t_ns:
            for j in range(n_sc):
                while p_scan[j] < len(scan_ns[j]) and scan_ns[j][p_scan[j]] <= p_next:
                    p_scan[j] += 1
            while p_gaze < len(g_stamp) and g_stamp[p_gaze] + gaze_lat_ns <= p_next:
                p_gaze += 1
            ku = (p_next - spec.start_ns) // dt_ns
            if negotiation is not None:  # this step's devices and joint command are not settled yet
                ku = min(ku, k - 1)
            kj = min(ku, k - 1)
            gi = p_gaze - 1
            view = ChairView(
                t_ns=p_next,
                scans=tuple(
                    (scan_ns[j][p_scan[j] - 1], scan_ranges[j][p_scan[j] - 1]) if p_scan[j] > 0 else None
                    for j in range(n_sc)
                ),
                gaze=(g_stamp[gi] + gaze_lat_ns, g_yaw[gi], g_valid[gi], g_conf[gi]) if gi >= 0 else None,
                user=(int(step_ns[ku]), float(user[ku, 0]), float(user[ku, 1])) if ku >= 0 else None,
                joint=(int(step_ns[kj]), float(joint[kj, 0]), float(joint[kj, 1])) if kj >= 0 else None,
            )
            held = onboard.tick(view)
            p_log.append(p_next + p_lat)
            p_stamp.append(p_next)
            p_cmd.append(held.published)
            p_fb.append(held.fallback or "")
            if out.help or negotiation is not None:  # shared control: every tick assists
                p_help_ticks += 1
                p_clamped += held.clamped
                if held.fallback is not None:
                    p_reasons[held.fallback] = p_reasons.get(held.fallback, 0) + 1
            p_next += p_period
        # Joint command through the safety layer.
        if negotiation is not None:
            if onboard is not None:  # the policy's hand on the assistant's device; a fallback releases it
                target = _onboard_target(held, out.lin, out.ang)
            else:
                target = a_cmd[a_ptr] if a_ptr >= 0 else (math.nan, math.nan)
            free = math.isnan(target[0])
            engaged += not free
            hip_u, hips[k], (lin_c, ang_c) = negotiation.step((out.lin, out.ang), None if free else target)
            user[k] = hip_u
        elif held is not None and out.help:
            lin_c = out.lin if held.lin is None else held.lin
            ang_c = out.ang if held.ang is None else held.ang
        else:
            lin_c, ang_c = a_cmd[a_ptr] if out.help and a_ptr >= 0 else (out.lin, out.ang)
        moving = lin_c != 0.0
        lin_c, ang_c = safe_command(lin_c, ang_c, clear, ch)
        stopped = moving and lin_c == 0.0
        stops += stopped and not was_stopped
        was_stopped = stop_state[k] = stopped
        joint[k] = (lin_c, ang_c)
        # Physics: acceleration limits, integration, and no passing through walls.
        v += max(-ch.lin_accel * dt, min(ch.lin_accel * dt, lin_c - v))
        w += max(-ch.ang_accel * dt, min(ch.ang_accel * dt, ang_c - w))
        v = max(-ch.max_lin, min(ch.max_lin, v))
        w = max(-ch.max_ang, min(ch.max_ang, w))
        nyaw = yaw + w * dt
        mid = yaw + 0.5 * w * dt
        nx, ny = x + v * math.cos(mid) * dt, y + v * math.sin(mid) * dt
        nyaw = (nyaw + math.pi) % (2 * math.pi) - math.pi
        contact = True
        if not course.footprint_collides(nx, ny, nyaw, ch.front, ch.back, ch.half_width):
            x, y, yaw = nx, ny, nyaw
            contact = False
        elif not course.footprint_collides(x, y, nyaw, ch.front, ch.back, ch.half_width):
            yaw, v = nyaw, 0.0
        elif not course.footprint_collides(nx, ny, yaw, ch.front, ch.back, ch.half_width):
            x, y, w = nx, ny, 0.0
        else:
            v = w = 0.0
        contacts += contact and not was_contact
        was_contact = contact_state[k] = contact
        twist[k] = (
            v + float(r_odom.normal(0.0, ch.odom_lin_std)),
            w + float(r_odom.normal(0.0, ch.odom_ang_std)),
        )

    n = last_k
    end_ns = spec.start_ns + n * dt_ns
    keep = [np.asarray(s, dtype=np.int64) < end_ns for s in scan_ns]
    a_log_arr = np.asarray(a_log, dtype=np.int64)
    g_stamp_arr = np.asarray(g_stamp, dtype=np.int64)
    helpk = np.arange(0, n, help_every)
    trace = Trace(
        spec=spec,
        step_ns=step_ns[:n],
        scan_ns=[np.asarray(s, dtype=np.int64)[m] for s, m in zip(scan_ns, keep, strict=True)],
        scan_ranges=[
            np.asarray(r, dtype=np.float32).reshape(-1, cfg.scanner.n_beams)[m]
            for r, m in zip(scan_ranges, keep, strict=True)
        ],
        gaze_stamp=g_stamp_arr,
        gaze_log=g_stamp_arr + gaze_lat_ns,
        gaze_yaw=np.asarray(g_yaw, dtype=np.float32),
        gaze_pitch=np.asarray(g_pitch, dtype=np.float32),
        gaze_conf=np.asarray(g_conf, dtype=np.float32),
        gaze_valid=np.asarray(g_valid, dtype=bool),
        user=user[:n],
        intended_ang=intended[:n],
        help=helpv[:n],
        help_ns=step_ns[helpk],
        help_val=helpv[helpk],
        assist_log=a_log_arr,
        assist_stamp=np.asarray(a_stamp, dtype=np.int64),
        assist=(
            hips[:n]
            if negotiation is not None and assistant is not None
            else np.asarray(a_cmd, dtype=np.float64).reshape(-1, 2)
        ),
        joint=joint[:n],
        pose=pose[:n],
        twist=twist[:n],
        reached=[(spec.start_ns + round(t * 1e9), g) for t, g in driver.reached],
        policy_log=np.asarray(p_log, dtype=np.int64),
        policy_stamp=np.asarray(p_stamp, dtype=np.int64),
        policy_cmd=np.asarray(p_cmd, dtype=np.float64).reshape(-1, 2),
        policy_fallback=p_fb,
        safety_stop=stop_state[:n],
        contact=contact_state[:n],
    )
    duration = n * dt
    trace.truth = {
        "seed": spec.seed,
        "noise_std": cfg.demonstrator.noise_std if present else None,
        "noise_tau_s": cfg.demonstrator.noise_tau if present else None,
        "demonstrator_delay_s": cfg.demonstrator.delay if present else None,
        **({"demonstrator_delay_wander": wandering} if wandering is not None else {}),
        "assist_latency_s": rates.assist_latency,
        "gaze_latency_s": rates.gaze_latency,
        "clock_offset_s": offset_ns * 1e-9,
        "clock_drift_ppm": drift * 1e6,
        "help_allowed": spec.help_allowed,
        "help_share": float(helpv[:n].mean()) if n else 0.0,
        "gaze_failure_share": failures.share(duration),
        "duration_s": duration,
        "goals": [g for _, g in driver.reached] if spec.goals is None else list(spec.goals),
        "goals_reached": len(driver.reached),
        "finished": spec.goals is not None and driver.goal is None,
        "repeat": spec.repeat,
        "safety_stops": stops,
        "collisions": contacts,
    }
    if negotiation is not None:
        trace.truth.update(shared_control="haptic-negotiation", assist_engaged_share=engaged / n if n else 0.0)
    trace.truth["completion_s"] = duration if trace.truth["finished"] else None
    if onboard is not None:
        trace.truth.update(
            policy_ticks=len(p_log),
            policy_help_ticks=p_help_ticks,
            fallbacks=sum(p_reasons.values()),
            fallback_reasons=dict(sorted(p_reasons.items())),
            clamped=p_clamped,
            policy_rate_hz=onboard.rate_hz,
            policy_latency_s=onboard.latency_s,
        )
    return trace
