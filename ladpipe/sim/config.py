"""Every constant of the simulator, in one place, documented (SI units: m, s, rad; times as int ns at the
edges).

``SimConfig`` is a frozen dataclass of frozen sub-configs; ``dataclasses.replace`` makes variants (tests
shorten
tracks, the CLI sets the demonstrator noise). Nothing else in ``ladpipe.sim`` holds a magic number that
changes
behaviour.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

__all__ = [
    "ChairConfig",
    "ClockConfig",
    "DemonstratorConfig",
    "DriverConfig",
    "GazeConfig",
    "OneShotConfig",
    "PolicyConfig",
    "RatesConfig",
    "ScannerConfig",
    "SessionPlanConfig",
    "SharedControlConfig",
    "SimConfig",
]


@dataclass(frozen=True)
class ChairConfig:
    """Powered wheelchair: footprint (base_link frame, origin between the drive wheels) and motion limits."""

    front: float = 0.55  #: footprint front edge, x (m)
    back: float = -0.45  #: footprint back edge, x (m)
    half_width: float = 0.33  #: footprint half width, y (m)
    max_lin: float = 1.0  #: |v| limit (m/s)
    max_ang: float = 1.2  #: |w| limit (rad/s)
    lin_accel: float = 0.8  #: |dv/dt| limit (m/s^2)
    ang_accel: float = 2.5  #: |dw/dt| limit (rad/s^2)
    safety_slow: float = 0.8  #: safety layer starts slowing when clearance ahead < this (m)
    safety_stop: float = 0.2  #: ... and halts at this clearance (m), as in the paper (~20 cm)
    safety_turn: float = 0.12  #: rotation is limited when any obstacle is nearer the footprint than this (m)
    odom_lin_std: float = 0.01  #: odometry twist noise (m/s)
    odom_ang_std: float = 0.01  #: odometry twist noise (rad/s)


@dataclass(frozen=True)
class ScannerConfig:
    """Hokuyo-like 2D laser scanner (UST-10LX class), three mounted on the chair."""

    fov_deg: float = 240.0
    increment_deg: float = 0.352
    n_beams: int = 682
    range_min: float = 0.02
    range_max: float = 5.6
    range_std: float = 0.012  #: Gaussian range noise (m)
    resolution: float = 0.001  #: ranges are quantised to this step (m)
    dropout_prob: float = 0.002  #: chance that a valid return reads Inf (specular surfaces)
    sweep_time: float = 0.025  #: time for one 360 deg mirror turn (s); LaserScan.time_increment = this / (360 / step)
    #: (name, x, y, yaw) mount poses in base_link: front corners and back centre.
    mounts: tuple[tuple[str, float, float, float], ...] = (
        ("front_left", 0.50, 0.29, 0.7854),
        ("front_right", 0.50, -0.29, -0.7854),
        ("back", -0.42, 0.0, 3.14159265358979),
    )


@dataclass(frozen=True)
class RatesConfig:
    """Publication rates (Hz) and fixed transport latencies (s) from stamp to log time."""

    physics: float = 50.0  #: simulation step; /user/cmd_vel, /assist/cmd_vel, /cmd_vel, /odom rate
    scan: float = 10.0
    scan_stagger: float = 0.003  #: scanner j is stamped j * this after scanner 0 (s)
    gaze: float = 30.0
    gaze_jitter: float = 0.002  #: camera frame time jitter std (s)
    help: float = 10.0
    gaze_latency: float = 0.040  #: gaze estimator processing time: log time = stamp + this
    assist_latency: float = 0.008  #: remote PC -> chair network latency: log time = send time + this


@dataclass(frozen=True)
class DriverConfig:
    """The driver: goal following, the simulated disability (right turns), tremor and the help button."""

    cruise: float = 0.7  #: preferred speed (m/s)
    k_ang: float = 1.6  #: heading error -> intended angular velocity (1/s)
    max_ang: float = 1.0  #: intended |w| cap (rad/s)
    lookahead: int = 9  #: path look-ahead in planner cells
    goal_radius: float = 0.45  #: a goal counts as reached within this distance (m)
    slow_radius: float = 1.2  #: the driver slows approaching the goal inside this distance (m)
    right_gain: float = 0.3  #: disability: right-turn commands are multiplied by this ...
    right_delay: float = 0.45  #: ... and delayed by this (s); left turns are unaffected
    tremor_hz: float = 5.0  #: tremor frequency (Hz)
    tremor_ang: float = 0.06  #: tremor amplitude on the angular axis (rad/s)
    tremor_lin: float = 0.03  #: tremor amplitude on the linear axis (m/s)
    jitter_ang: float = 0.04  #: coloured hand noise std on the angular axis (rad/s)
    jitter_tau: float = 0.3  #: its correlation time (s)
    help_right: float = 0.7  #: press help when the intended right turn exceeds this (rad/s) ...
    help_tight: float = 0.25  #: ... or the nearest obstacle is closer to the footprint than this (m)
    help_react: float = 0.3  #: need must last this long before the press (s)
    help_min_hold: float = 1.5  #: a press lasts at least this long (s)
    help_release: float = 0.8  #: release after the need has gone for this long (s)
    stuck_time: float = 2.5  #: no progress this long -> back up (s)
    backup_time: float = 1.2  #: backing-up manoeuvre duration (s)
    planner_cell: float = 0.1  #: planner grid cell (m)
    planner_wall_cost: float = 8.0  #: extra path cost near walls (per cell, at contact)
    planner_margin: float = 0.75  #: clearance below which the extra cost applies (m)


@dataclass(frozen=True)
class GazeConfig:
    """Driver gaze estimate: yaw towards the path look-ahead point on the way to the intended goal."""

    yaw_std: float = 0.06  #: estimation noise (rad)
    pitch_mean: float = -0.25
    pitch_std: float = 0.03
    max_yaw: float = 1.4  #: the head turns at most this far (rad)
    fail_share: float = 0.10  #: target share of time in failure
    fail_min: float = 0.5  #: failure duration range (s)
    fail_max: float = 3.0
    fail_missing_prob: float = 0.5  #: a failure is missing messages with this probability, else valid=false/NaN
    confidence_mean: float = 0.85


@dataclass(frozen=True)
class DemonstratorConfig:
    """The remote demonstrator y = f(u, x) + noise (see ``ladpipe.sim.assistant``)."""

    noise_std: float = 0.05  #: std of the demonstrator's angular noise (rad/s): the floor a model can reach
    noise_tau: float = 0.05  #: noise correlation time (s; AR(1))
    delay: float = 0.25  #: reaction delay: uses inputs logged at least this long before acting (s)
    #: the delay wanders up to this either side of ``delay`` within a session (s; 0: steady, see ``reaction``)
    delay_swing: float = 0.0
    delay_slow_period: float = 40.0  #: period of the wandering delay's slow swing (s)
    delay_fast_period: float = 11.0  #: ... and of its faster one (s)
    k_user: float = 0.6  #: weight of the driver's angular command, right turns un-attenuated
    right_gain: float = 0.3  #: the demonstrator's model of the driver's right-turn attenuation
    k_gaze: float = 1.1  #: weight of the gaze yaw (rad/s per rad)
    gaze_scale: float = 0.9  #: gaze yaw saturates smoothly (tanh) beyond this (rad)
    gaze_max_age: float = 0.15  #: older gaze samples are ignored (s)
    #: weight of the obstacle-avoidance term: she keeps wider clearances than the driver's planner, so near
    #: obstacles and in passages the scan shapes her help as much as the driver's command does
    k_avoid: float = 6.0
    avoid_range: float = 1.6  #: obstacles farther than this from the base do not count (m)
    max_ang: float = 1.0  #: smooth saturation of the output (rad/s)


@dataclass(frozen=True)
class ClockConfig:
    """Clocks: log time is the chair's; /assist/cmd_vel stamps come from the remote PC."""

    start_ns: int = 1_561_370_400_000_000_000  #: first session starts 2019-06-24 10:00:00 UTC (chair clock)
    session_gap_s: float = 300.0  #: pause between sessions
    offset_range_s: float = 0.25  #: remote clock offset drawn in [-x, x] (s)
    drift_range_ppm: float = 80.0  #: remote clock drift drawn in [-x, x] (ppm)


@dataclass(frozen=True)
class SessionPlanConfig:
    """The experiment's sessions (Table II design)."""

    practice_fraction: float = 0.2  #: practice length as a share of ``minutes`` ...
    practice_max_min: float = 2.0  #: ... capped at this (min)
    track_timeout_s: float = 360.0  #: a test track ends after this even if unfinished (s)
    driver: str = "P1"
    demonstrator: str = "D1"
    day: int = 1


@dataclass(frozen=True)
class PolicyConfig:
    """A learned policy driving the test tracks through ``ladpipe.runtime`` (``simulate --policy``)."""

    #: Tick to command applied (s): the runtime's per-tick budget on the chair.
    latency_s: float = 0.002
    #: Grid rate (Hz); ``None``: the artifact's protocol rate (4 Hz for generalisation-2019).
    rate_hz: float | None = None
    #: Repetitions of each test track per condition with ``--policy`` when ``--repeats`` is not given.
    repeats: int = 3


@dataclass(frozen=True)
class SharedControlConfig:
    """The 2016 haptic negotiation model (paper section III-B, Fig. 2) and the hands on the two devices.

    Per axis (linear, angular) the user's and the assistant's interaction points (HIP 1, 2) are tied to the
    negotiated point (NIP) by spring-dampers (``kp``, ``kd_hn``), the NIP to the origin by (``kp``, ``kd_no``);
    each hand pulls its device towards where its owner wants it (``hand_k``, ``hand_d``); a released hand
    (the assistant not intervening) only rests on it (``released_d``). Positions are in velocity units (a
    device held alone at ``v`` commands ``v``; see ``ladpipe.sim.shared``). Masses and hands are not in the
    paper: ours are assumptions.
    """

    kp: float = 15.0  #: K_p,hn = K_p,no (kg/s^2), as the paper gives
    kd_hn: float = 0.25  #: K_d,hn (kg/s), HIP <-> NIP
    kd_no: float = 0.2  #: K_d,no (kg/s), NIP <-> origin
    nip_mass: float = 0.05  #: virtual mass of the NIP (kg; assumption)
    device_mass: float = 0.3  #: device handle plus hand (kg; assumption)
    hand_k: float = 60.0  #: a holding hand's stiffness (N/m)
    hand_d: float = 3.0  #: ... and damping (kg/s)
    released_d: float = 2.0  #: a resting, released hand's damping (kg/s)


@dataclass(frozen=True)
class OneShotConfig:
    """The 2016 one-shot experiment (``simulate --protocol one-shot-2016``): laps and the assistant."""

    laps: int = 12  #: lap 1 practice, lap 2 the one-shot demonstration, laps 3..12 estimation trials
    lap_timeout_s: float = 120.0  #: a lap ends after this even if unfinished (s)
    course: str = "lab"
    rate: float = 20.0  #: physics, command, odometry and scan rate (Hz): the paper's 20 Hz
    driver_cruise: float = 0.45  #: the subject's preferred speed: new to the haptic joystick (m/s)
    near_range: float = 0.7  #: she intervenes when the merged scan's nearest return is closer than this (m) ...
    slow_share: float = 0.5  #: ... or the driver goes slower than this share of ``pace`` ...
    slow_for: float = 0.8  #: ... for this long (s)
    pace: float = 0.6  #: the pace she pushes for (m/s)
    hold: float = 1.0  #: she intervenes for at least this long (s)
    k_avoid: float = 1.2  #: her steering away from obstacles (rad/s per unit of ``avoid``)
    slow_near: float = 0.3  #: her linear command near obstacles (m/s)
    noise_std: float = 0.03  #: her command noise (AR(1), both axes)
    noise_tau: float = 0.2  #: its correlation time (s)
    delay: float = 0.25  #: her reaction delay (s)


@dataclass(frozen=True)
class SimConfig:
    """All simulator constants."""

    chair: ChairConfig = field(default_factory=ChairConfig)
    scanner: ScannerConfig = field(default_factory=ScannerConfig)
    rates: RatesConfig = field(default_factory=RatesConfig)
    driver: DriverConfig = field(default_factory=DriverConfig)
    gaze: GazeConfig = field(default_factory=GazeConfig)
    demonstrator: DemonstratorConfig = field(default_factory=DemonstratorConfig)
    clock: ClockConfig = field(default_factory=ClockConfig)
    plan: SessionPlanConfig = field(default_factory=SessionPlanConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    shared: SharedControlConfig = field(default_factory=SharedControlConfig)
    one_shot: OneShotConfig = field(default_factory=OneShotConfig)

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (for metadata and reports)."""
        return asdict(self)
