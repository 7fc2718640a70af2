"""A lab's own recordings, for trying ladpipe on topics, types and names that are not the simulator's.

Writes ROS 1 bags (``.bag``, format 2.0, lz4 chunks) of a chair with one front laser scanner (mounted by
``/tf_static``), the driver on a ``sensor_msgs/Joy`` joystick (``axes[1]`` forward and ``axes[0]`` turn, both
normalised; the help button is ``buttons[0]``), the gaze estimate as a direction vector
(``geometry_msgs/Vector3Stamped``, NaN while the tracker has lost the face), and the remote expert's command as a
``geometry_msgs/TwistStamped`` stamped by her own PC's clock, the base's safety state as a ``std_msgs/UInt8``
(2 while the safety layer halts the chair) and its bumper as a ``std_msgs/Bool``. The motion comes from ladpipe's
simulator; only the recording's shape is the lab's. ``my-lab.yaml`` beside this file is the protocol that maps
it; nothing in ladpipe needs editing.

The test tracks are the lab's recorded trials for Table II (``ladpipe trials OUT_DIR/sessions.yaml --protocol
examples/lab/my-lab.yaml``): each names its ``condition``, and nothing in the manifest comes from the
simulator. Both tracks are driven with the expert's help (``human``) and without (``nohelp``); the ``policy``
trial of track 1 is a stand-in: the driver alone again (fresh noise), since this example has no policy on the
chair to record.

    python examples/lab/make_recording.py OUT_DIR [--minutes 2] [--seed 0] [--delay 0.30] [--delay-swing 0.11]
    ladpipe ingest OUT_DIR/sessions.yaml --out lab/ingested
    ladpipe sync --ingested lab/ingested --out lab/synced --protocol examples/lab/my-lab.yaml
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ladpipe.sessions import Session, write_sessions
from ladpipe.sim import SimConfig, load_course, plan_sessions, ros2_typestore, run_session
from ladpipe.sim.reaction import wander_problem
from ladpipe.sim.ros import Topic, iter_messages
from ladpipe.sim.writers import write_log

#: The lab's topics (ROS 2 type names; the bag writer stores their ROS 1 definitions).
TOPICS = (
    Topic("/tf_static", "tf2_msgs/msg/TFMessage", latched=True),
    Topic("/base_scan", "sensor_msgs/msg/LaserScan"),
    Topic("/joy", "sensor_msgs/msg/Joy"),
    Topic("/head/gaze_direction", "geometry_msgs/msg/Vector3Stamped"),
    Topic("/teleop/cmd_vel", "geometry_msgs/msg/TwistStamped"),
    Topic("/base/cmd_vel", "geometry_msgs/msg/Twist"),
    Topic("/odom", "nav_msgs/msg/Odometry"),
    Topic("/base/safety_state", "std_msgs/msg/UInt8"),
    Topic("/base/bumper", "std_msgs/msg/Bool"),
)
#: Full joystick deflection in m/s and rad/s (the protocol's scales).
JOY_LIN, JOY_ANG = 0.6, 0.8
SCANNER = "front_left"
#: Recorded session -> the plan's session it drives; ``None``: the same id.
SESSIONS: dict[str, str | None] = {
    "train-A": None,
    "train-B": None,
    "test-C-track1-help": None,
    "test-C-track2-help": None,
    "test-C-track1-nohelp": None,
    "test-C-track2-nohelp": None,
    "test-C-track1-policy": "test-C-track1-nohelp-r2",  # a stand-in: no policy drives in this example
}
#: Test sessions' conditions, by how they are driven.
CONDITIONS = {"help": "human", "nohelp": "nohelp", "policy": "policy"}
#: The safety state the base publishes while its safety layer halts the chair (0 otherwise).
HALTED = 2


def lab_messages(records: Iterable[tuple[int, str, Any]]) -> Iterator[tuple[int, str, Any]]:
    """The simulator's messages reshaped into the lab's: one scanner, Joy, a gaze vector, renamed topics."""
    t = ros2_typestore().types
    joy_type, vec3 = t["sensor_msgs/msg/Joy"], t["geometry_msgs/msg/Vector3"]
    vec3s = t["geometry_msgs/msg/Vector3Stamped"]
    help_on = 0
    for log_ns, topic, msg in records:
        if topic == "/tf_static":
            mine = [tr for tr in msg.transforms if tr.child_frame_id == f"scanner_{SCANNER}"]
            for tr in mine:
                tr.child_frame_id = "laser"
            yield log_ns, topic, type(msg)(transforms=mine)
        elif topic == f"/scan_{SCANNER}":
            msg.header.frame_id = "laser"
            yield log_ns, "/base_scan", msg
        elif topic == "/help_button":
            help_on = int(bool(msg.data))
        elif topic == "/user/cmd_vel":
            axes = np.array([msg.angular.z / JOY_ANG, msg.linear.x / JOY_LIN], dtype=np.float32)
            header = t["std_msgs/msg/Header"](stamp=_stamp(t, log_ns), frame_id="joy")
            yield log_ns, "/joy", joy_type(header=header, axes=axes, buttons=np.array([help_on, 0], dtype=np.int32))
        elif topic == "/gaze":
            ok = bool(msg.valid) and math.isfinite(msg.yaw)
            x, y = (math.cos(msg.yaw), math.sin(msg.yaw)) if ok else (math.nan, math.nan)
            yield log_ns, "/head/gaze_direction", vec3s(header=msg.header, vector=vec3(x=x, y=y, z=0.0))
        elif topic == "/assist/cmd_vel":
            yield log_ns, "/teleop/cmd_vel", msg
        elif topic == "/cmd_vel":
            yield log_ns, "/base/cmd_vel", msg
        elif topic == "/odom":
            yield log_ns, topic, msg
        elif topic == "/safety_stop":
            yield log_ns, "/base/safety_state", t["std_msgs/msg/UInt8"](data=HALTED if msg.data else 0)
        elif topic == "/bumper":
            yield log_ns, "/base/bumper", msg


def _stamp(t: Any, ns: int) -> Any:
    return t["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def make_recordings(out: Path, minutes: float = 2.0, seed: int = 0, *, delay: float | None = None,
                    delay_swing: float = 0.0) -> Path:
    """Write the lab's bags and their ``sessions.yaml`` into ``out``; returns the sessions.yaml path.

    ``delay``: the expert's mean reaction delay (s; None: the simulator's); ``delay_swing``: how far it wanders
    either side within each session (slow and faster swings), as a human's does."""
    out.mkdir(parents=True, exist_ok=True)
    cfg = SimConfig()
    expert = cfg.demonstrator if delay is None else dataclasses.replace(cfg.demonstrator, delay=delay)
    cfg = dataclasses.replace(cfg, demonstrator=dataclasses.replace(expert, delay_swing=delay_swing))
    manifest = []
    planned = {p.spec.id: p for p in plan_sessions(minutes, seed, cfg, repeats=2)}
    for sid, source in SESSIONS.items():
        p = planned[source or sid]
        trace = run_session(p.spec, load_course(p.spec.course), cfg)
        log = out / f"{sid}.bag"
        topics = [t for t in TOPICS if t.name != "/teleop/cmd_vel" or trace.assist_log.size]  # the expert's, if there
        write_log(log, "bag", topics, lab_messages(iter_messages(trace, cfg)), {})
        condition = CONDITIONS[sid.rsplit("-", 1)[1]] if p.role == "test" else None
        manifest.append(
            Session(
                id=sid,
                log=log.resolve(),
                course=p.spec.course,
                day=1,
                driver="P07",
                demonstrator="OT2" if p.spec.help_allowed else "none",
                role=p.role,
                track=p.track,
                lap=p.lap,
                extra={} if condition is None else {"condition": condition},
            )
        )
    dest = out / "sessions.yaml"
    write_sessions(dest, manifest)
    return dest


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path)
    ap.add_argument("--minutes", type=float, default=2.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--delay", type=float, default=None, help="the expert's mean reaction delay (s)")
    ap.add_argument("--delay-swing", type=float, default=0.0, help="it wanders this far either side (s)")
    args = ap.parse_args()
    problem = wander_problem(SimConfig().demonstrator.delay if args.delay is None else args.delay, args.delay_swing)
    if problem:
        ap.error(problem)
    print(make_recordings(args.out, args.minutes, args.seed, delay=args.delay, delay_swing=args.delay_swing))


if __name__ == "__main__":
    main()
