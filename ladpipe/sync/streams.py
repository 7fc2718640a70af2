"""Which message fields each protocol role contributes, and under which synced column names."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ROLE_FIELDS", "SCAN_FIELDS", "RoleFields"]


@dataclass(frozen=True)
class RoleFields:
    """Fields read from a role's topic: synced column -> candidate field paths (first found wins)."""

    columns: dict[str, tuple[str, ...]]
    required: tuple[str, ...]


_LIN = ("twist.linear.x", "linear.x")
_ANG = ("twist.angular.z", "angular.z")

ROLE_FIELDS: dict[str, RoleFields] = {
    "gaze": RoleFields(
        {"gaze_yaw": ("yaw",), "gaze_confidence": ("confidence",), "gaze_valid": ("valid",)},
        required=("gaze_yaw",),
    ),
    "user_cmd": RoleFields({"user_lin": _LIN, "user_ang": _ANG}, required=("user_lin", "user_ang")),
    "assist_cmd": RoleFields({"assist_lin": _LIN, "assist_ang": _ANG}, required=("assist_lin", "assist_ang")),
    "joint_cmd": RoleFields({"joint_lin": _LIN, "joint_ang": _ANG}, required=("joint_lin", "joint_ang")),
    "help": RoleFields({"help": ("data",)}, required=("help",)),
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
