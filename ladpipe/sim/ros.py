"""ROS side of the simulator: the type stores (with the custom GazeEstimate), the topic table, and messages.

``iter_messages`` turns a :class:`~ladpipe.sim.engine.Trace` into ``(log_time_ns, topic, message)`` in
log-time
order, with messages as ROS 2 (Humble) type-store objects; the writers serialise them as CDR or ROS 1.
"""

from __future__ import annotations

import functools
import heapq
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from ladpipe.sim.config import SimConfig
from ladpipe.sim.engine import Trace

__all__ = [
    "GAZE_MSG",
    "GAZE_TYPE",
    "POLICY_FALLBACK_TOPIC",
    "POLICY_TOPIC",
    "TOPICS",
    "Topic",
    "iter_messages",
    "ros1_typestore",
    "ros2_typestore",
]

GAZE_TYPE = "ladpipe_msgs/msg/GazeEstimate"
GAZE_MSG = Path(__file__).resolve().parent / "msg" / "ladpipe_msgs" / "msg" / "GazeEstimate.msg"


@dataclass(frozen=True)
class Topic:
    name: str
    msgtype: str
    latched: bool = False


#: The simulator's topics (see the topic contract in DESIGN/README); scanner topics follow the mounts.
TOPICS: tuple[Topic, ...] = (
    Topic("/tf_static", "tf2_msgs/msg/TFMessage", latched=True),
    Topic("/scan_front_left", "sensor_msgs/msg/LaserScan"),
    Topic("/scan_front_right", "sensor_msgs/msg/LaserScan"),
    Topic("/scan_back", "sensor_msgs/msg/LaserScan"),
    Topic("/gaze", GAZE_TYPE),
    Topic("/user/cmd_vel", "geometry_msgs/msg/Twist"),
    Topic("/assist/cmd_vel", "geometry_msgs/msg/TwistStamped"),
    Topic("/help_button", "std_msgs/msg/Bool"),
    Topic("/cmd_vel", "geometry_msgs/msg/Twist"),
    Topic("/odom", "nav_msgs/msg/Odometry"),
    Topic("/safety_stop", "std_msgs/msg/Bool"),
    Topic("/bumper", "std_msgs/msg/Bool"),
)
#: The on-board policy's commands (``simulate --policy``): TwistStamped, stamped with its tick (chair clock),
#: logged when sent; one per grid tick.
POLICY_TOPIC = Topic("/policy/cmd_vel", "geometry_msgs/msg/TwistStamped")
#: Alongside each ``/policy/cmd_vel``: why the runtime fell back to the driver's command ("" when it did not).
POLICY_FALLBACK_TOPIC = Topic("/policy/fallback", "std_msgs/msg/String")


def _with_gaze(store: Typestore) -> Typestore:
    store.register(get_types_from_msg(GAZE_MSG.read_text(encoding="utf-8"), GAZE_TYPE))
    return store


@functools.cache
def ros2_typestore() -> Typestore:
    """ROS 2 Humble types plus ``ladpipe_msgs/msg/GazeEstimate`` (from the shipped .msg file)."""
    return _with_gaze(get_typestore(Stores.ROS2_HUMBLE))


@functools.cache
def ros1_typestore() -> Typestore:
    """ROS 1 Noetic types plus the gaze type, for ROS 1 message definitions and md5 sums."""
    store = _with_gaze(get_typestore(Stores.ROS1_NOETIC))
    if "tf2_msgs/msg/TFMessage" not in store.fielddefs:  # noetic's store ships without tf2_msgs
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    return store


class _Builder:
    """Message constructors bound to the ROS 2 type store."""

    def __init__(self) -> None:
        t = ros2_typestore().types
        self.Time = t["builtin_interfaces/msg/Time"]
        self.Header = t["std_msgs/msg/Header"]
        self.Vector3 = t["geometry_msgs/msg/Vector3"]
        self.Quaternion = t["geometry_msgs/msg/Quaternion"]
        self.Point = t["geometry_msgs/msg/Point"]
        self.Pose = t["geometry_msgs/msg/Pose"]
        self.Twist = t["geometry_msgs/msg/Twist"]
        self.TwistStamped = t["geometry_msgs/msg/TwistStamped"]
        self.PoseCov = t["geometry_msgs/msg/PoseWithCovariance"]
        self.TwistCov = t["geometry_msgs/msg/TwistWithCovariance"]
        self.Odometry = t["nav_msgs/msg/Odometry"]
        self.LaserScan = t["sensor_msgs/msg/LaserScan"]
        self.Bool = t["std_msgs/msg/Bool"]
        self.String = t["std_msgs/msg/String"]
        self.Transform = t["geometry_msgs/msg/Transform"]
        self.TransformStamped = t["geometry_msgs/msg/TransformStamped"]
        self.TFMessage = t["tf2_msgs/msg/TFMessage"]
        self.Gaze = t[GAZE_TYPE]
        self.zero3 = self.Vector3(x=0.0, y=0.0, z=0.0)
        self.pose_cov = np.diag([1e-3, 1e-3, 1e6, 1e6, 1e6, 1e-2]).ravel().astype(np.float64)
        self.twist_cov = np.diag([1e-4, 1e-4, 1e6, 1e6, 1e6, 1e-4]).ravel().astype(np.float64)

    def header(self, ns: int, frame: str) -> Any:
        return self.Header(stamp=self.Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=frame)

    def quat(self, yaw: float) -> Any:
        return self.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))

    def twist(self, lin: float, ang: float) -> Any:
        return self.Twist(linear=self.Vector3(x=lin, y=0.0, z=0.0), angular=self.Vector3(x=0.0, y=0.0, z=ang))


@functools.cache
def _builder() -> _Builder:
    return _Builder()


def _tf_static(tr: Trace, cfg: SimConfig, b: _Builder) -> Iterator[tuple[int, str, Any]]:
    t0 = int(tr.step_ns[0]) if tr.step_ns.size else tr.spec.start_ns
    tfs = [
        b.TransformStamped(
            header=b.header(t0, "base_link"),
            child_frame_id=f"scanner_{name}",
            transform=b.Transform(translation=b.Vector3(x=x, y=y, z=0.35), rotation=b.quat(yaw)),
        )
        for name, x, y, yaw in cfg.scanner.mounts
    ]
    yield t0, "/tf_static", b.TFMessage(transforms=tfs)


def _scans(tr: Trace, cfg: SimConfig, b: _Builder, j: int) -> Iterator[tuple[int, str, Any]]:
    name = cfg.scanner.mounts[j][0]
    sc = cfg.scanner
    inc = math.radians(sc.increment_deg)
    amin = -inc * (sc.n_beams - 1) / 2
    empty = np.zeros(0, dtype=np.float32)
    topic, frame = f"/scan_{name}", f"scanner_{name}"
    tinc = sc.sweep_time * sc.increment_deg / 360.0
    for ns, ranges in zip(tr.scan_ns[j].tolist(), tr.scan_ranges[j], strict=True):
        yield (
            ns,
            topic,
            b.LaserScan(
                header=b.header(ns, frame),
                angle_min=amin,
                angle_max=amin + inc * (sc.n_beams - 1),
                angle_increment=inc,
                time_increment=tinc,
                scan_time=1.0 / cfg.rates.scan,
                range_min=sc.range_min,
                range_max=sc.range_max,
                ranges=ranges,
                intensities=empty,
            ),
        )


def _gaze(tr: Trace, b: _Builder) -> Iterator[tuple[int, str, Any]]:
    for log, st, yaw, pitch, conf, ok in zip(
        tr.gaze_log.tolist(),
        tr.gaze_stamp.tolist(),
        tr.gaze_yaw.tolist(),
        tr.gaze_pitch.tolist(),
        tr.gaze_conf.tolist(),
        tr.gaze_valid.tolist(),
        strict=True,
    ):
        yield (
            log,
            "/gaze",
            b.Gaze(header=b.header(st, "base_link"), yaw=yaw, pitch=pitch, confidence=conf, valid=ok),
        )


def _twists(ns: list[int], cmds: np.ndarray[Any, Any], topic: str, b: _Builder) -> Iterator[tuple[int, str, Any]]:
    for t, (lin, ang) in zip(ns, cmds.tolist(), strict=True):
        yield t, topic, b.twist(lin, ang)


def _assist(tr: Trace, b: _Builder) -> Iterator[tuple[int, str, Any]]:
    for log, st, (lin, ang) in zip(tr.assist_log.tolist(), tr.assist_stamp.tolist(), tr.assist.tolist(), strict=True):
        yield (
            log,
            "/assist/cmd_vel",
            b.TwistStamped(header=b.header(st, "base_link"), twist=b.twist(lin, ang)),
        )


def _policy(tr: Trace, b: _Builder) -> Iterator[tuple[int, str, Any]]:
    for log, st, (lin, ang) in zip(
        tr.policy_log.tolist(), tr.policy_stamp.tolist(), tr.policy_cmd.tolist(), strict=True
    ):
        yield (
            log,
            POLICY_TOPIC.name,
            b.TwistStamped(header=b.header(st, "base_link"), twist=b.twist(lin, ang)),
        )


def _policy_fallback(tr: Trace, b: _Builder) -> Iterator[tuple[int, str, Any]]:
    for log, reason in zip(tr.policy_log.tolist(), tr.policy_fallback, strict=True):
        yield log, POLICY_FALLBACK_TOPIC.name, b.String(data=reason)


def _help(tr: Trace, b: _Builder) -> Iterator[tuple[int, str, Any]]:
    for t, v in zip(tr.help_ns.tolist(), tr.help_val.tolist(), strict=True):
        yield t, "/help_button", b.Bool(data=v)


def _changes(steps: list[int], state: Any, topic: str, b: _Builder) -> Iterator[tuple[int, str, Any]]:
    """A per-step state published at the first step and whenever it changes (an event topic: a bumper, the
    safety layer's stop)."""
    last: bool | None = None
    for t, v in zip(steps, state.tolist(), strict=True):
        if v != last:
            yield t, topic, b.Bool(data=bool(v))
            last = v


def _odom(tr: Trace, b: _Builder) -> Iterator[tuple[int, str, Any]]:
    for t, (x, y, yaw), (v, w) in zip(tr.step_ns.tolist(), tr.pose.tolist(), tr.twist.tolist(), strict=True):
        pose = b.PoseCov(pose=b.Pose(position=b.Point(x=x, y=y, z=0.0), orientation=b.quat(yaw)), covariance=b.pose_cov)
        yield (
            t,
            "/odom",
            b.Odometry(
                header=b.header(t, "odom"),
                child_frame_id="base_link",
                pose=pose,
                twist=b.TwistCov(twist=b.twist(v, w), covariance=b.twist_cov),
            ),
        )


def topics_for(tr: Trace) -> list[Topic]:
    """The topics this trace publishes (no /assist/cmd_vel when the demonstrator was absent, /policy/cmd_vel
    and /policy/fallback only when a policy drove)."""
    out = [t for t in TOPICS if (t.name != "/assist/cmd_vel" or tr.assist_log.size) and t.name not in tr.omit]
    return [*out, POLICY_TOPIC, POLICY_FALLBACK_TOPIC] if tr.policy_log.size else out


def iter_messages(tr: Trace, cfg: SimConfig) -> Iterator[tuple[int, str, Any]]:
    """Every message of the trace as ``(log_time_ns, topic, message)``, merged in log-time order.

    Ties keep the topic-table order, so the output is deterministic.
    """
    b = _builder()
    steps = tr.step_ns.tolist()
    streams: list[Iterator[tuple[int, str, Any]]] = [
        _tf_static(tr, cfg, b),
        *(_scans(tr, cfg, b, j) for j in range(len(cfg.scanner.mounts))),
        *([] if "/gaze" in tr.omit else [_gaze(tr, b)]),
        _twists(steps, tr.user, "/user/cmd_vel", b),
        _assist(tr, b),
        *([] if "/help_button" in tr.omit else [_help(tr, b)]),
        _twists(steps, tr.joint, "/cmd_vel", b),
        _odom(tr, b),
        *([] if "/safety_stop" in tr.omit else [_changes(steps, tr.safety_stop, "/safety_stop", b)]),
        *([] if "/bumper" in tr.omit else [_changes(steps, tr.contact, "/bumper", b)]),
        _policy(tr, b),
        _policy_fallback(tr, b),
    ]
    order = {t.name: i for i, t in enumerate((*TOPICS, POLICY_TOPIC, POLICY_FALLBACK_TOPIC))}
    yield from heapq.merge(*streams, key=lambda m: (m[0], order[m[1]]))
