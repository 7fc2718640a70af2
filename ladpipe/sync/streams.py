"""The default field expressions of each protocol role, by message type, and the synced columns they give.

Each column lists candidate expressions (``ladpipe.runtime.fields``); the first whose fields the topic has wins,
which picks the message type: Twist / TwistStamped / sensor_msgs/Joy (axes[1] forward, axes[0] turn, both
normalised: map them with a scale in the protocol) for commands; the simulator's gaze message, Vector3Stamped or
PointStamped (a direction: its yaw) for gaze; std_msgs/Bool or a Joy button for help. A protocol's own mapping
replaces the candidates of the columns it sets.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ROLE_FIELDS", "SCAN_FIELDS", "RoleFields"]


@dataclass(frozen=True)
class RoleFields:
    """Fields read from a role's topic: synced column -> candidate field expressions (first found wins)."""

    columns: dict[str, tuple[str, ...]]
    required: tuple[str, ...]


_LIN = ("twist.linear.x", "linear.x", "axes[1]")
_ANG = ("twist.angular.z", "angular.z", "axes[0]")

ROLE_FIELDS: dict[str, RoleFields] = {
    "gaze": RoleFields(
        {
            "gaze_yaw": ("yaw", "atan2(vector.y, vector.x)", "atan2(point.y, point.x)"),
            "gaze_confidence": ("confidence",),
            "gaze_valid": ("valid", "isfinite(vector.x) * isfinite(vector.y)", "isfinite(point.x) * isfinite(point.y)"),
        },
        required=("gaze_yaw",),
    ),
    "user_cmd": RoleFields({"user_lin": _LIN, "user_ang": _ANG}, required=("user_lin", "user_ang")),
    "assist_cmd": RoleFields({"assist_lin": _LIN, "assist_ang": _ANG}, required=("assist_lin", "assist_ang")),
    "joint_cmd": RoleFields({"joint_lin": _LIN, "joint_ang": _ANG}, required=("joint_lin", "joint_ang")),
    "help": RoleFields({"help": ("data", "buttons[0] > 0")}, required=("help",)),
    "odom": RoleFields(
        {
            "x": ("pose.pose.position.x",),
            "y": ("pose.pose.position.y",),
            "_qx": ("pose.pose.orientation.x",),
            "_qy": ("pose.pose.orientation.y",),
            "_qz": ("pose.pose.orientation.z",),
            "_qw": ("pose.pose.orientation.w",),
        },
        required=("x", "y", "_qx", "_qy", "_qz", "_qw"),
    ),
}

SCAN_FIELDS = RoleFields(
    {
        "frame_id": ("header.frame_id", "frame_id"),
        "angle_min": ("angle_min",),
        "angle_increment": ("angle_increment",),
        "range_min": ("range_min",),
        "range_max": ("range_max",),
    },
    required=("angle_min", "angle_increment", "range_min", "range_max"),
)
