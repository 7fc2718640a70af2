"""Frames and planar transforms, once: frame ids, quaternion yaw, TF trees and scanner mounts.

Sync (mounts for the training data, odometry yaw) and replay (mounts on the chair) both use these, so a scan
is placed the same way in training and on the wheelchair. Transforms are the rows ``ladpipe ingest`` writes
for ``tf2_msgs/TFMessage`` (``/tf_static`` and ``/tf``): dicts with ``header.frame_id``, ``child_frame_id``
and ``transform.translation`` / ``transform.rotation``. Frame ids are compared without their leading ``/``
(ROS 1 logs often write ``/base_link``, tf2 drops it). numpy and the standard library only.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, overload

import numpy as np

from ladpipe.arrays import F64

__all__ = ["TF_TOPICS", "BrokenChainError", "Pose2D", "TfTree", "frame_id", "quaternion_yaw"]

#: Where tf2 publishes transforms: the static ones (mounts) first, then the dynamic ones.
TF_TOPICS = ("/tf_static", "/tf")

_MAX_DEPTH = 64  # frames between a scanner and the base: more means a cycle


def frame_id(name: str) -> str:
    """A frame id as tf2 spells it: without the leading ``/`` (``/laser`` and ``laser`` are one frame)."""
    return str(name).lstrip("/")


@overload
def quaternion_yaw(x: float, y: float, z: float, w: float) -> float: ...
@overload
def quaternion_yaw(x: F64, y: F64, z: F64, w: F64) -> F64: ...
def quaternion_yaw(x: Any, y: Any, z: Any, w: Any) -> Any:
    """Yaw (rotation about z, rad in [-pi, pi]) of unit quaternions: floats, or numpy arrays elementwise."""
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return float(yaw) if np.ndim(yaw) == 0 else yaw


@dataclass(frozen=True)
class Pose2D:
    """A planar rigid transform: the child frame's origin and heading in its parent frame."""

    x: float
    y: float
    yaw: float

    def compose(self, child: Pose2D) -> Pose2D:
        """``self`` (parent in grandparent) after ``child`` (child in parent): child in grandparent."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Pose2D(
            self.x + c * child.x - s * child.y,
            self.y + s * child.x + c * child.y,
            math.atan2(math.sin(self.yaw + child.yaw), math.cos(self.yaw + child.yaw)),
        )


class BrokenChainError(LookupError):
    """No chain of transforms leads from a frame to the base frame."""

    def __init__(self, frame: str, base: str, known: Iterable[str]) -> None:
        self.frame, self.base, self.known = frame, base, sorted(known)
        super().__init__(f"no transform chain from {frame!r} to {base!r}")


class TfTree:
    """Each child frame's parent and planar pose in it, from TFMessage rows (the latest transform wins)."""

    def __init__(self) -> None:
        self.edges: dict[str, tuple[str, Pose2D]] = {}

    def add(self, transforms: Iterable[Mapping[str, Any]]) -> bool:
        """Add a TFMessage's ``transforms``; True when an edge is new or moved.

        Raises KeyError or TypeError on a transform without the TFMessage fields.
        """
        changed = False
        for tf in transforms:
            t, q = tf["transform"]["translation"], tf["transform"]["rotation"]
            child = frame_id(tf["child_frame_id"])
            yaw = quaternion_yaw(float(q["x"]), float(q["y"]), float(q["z"]), float(q["w"]))
            edge = (frame_id(tf["header"]["frame_id"]), Pose2D(float(t["x"]), float(t["y"]), yaw))
            if self.edges.get(child) != edge:
                self.edges[child] = edge
                changed = True
        return changed

    def pose(self, frame: str, base: str) -> Pose2D:
        """``frame``'s pose in ``base``, composed along the tree; :class:`BrokenChainError` if there is none."""
        cur, goal = frame_id(frame), frame_id(base)
        pose = Pose2D(0.0, 0.0, 0.0)
        for _ in range(_MAX_DEPTH):
            if cur == goal:
                return pose
            if cur not in self.edges:
                break
            parent, edge = self.edges[cur]
            pose, cur = edge.compose(pose), parent
        raise BrokenChainError(frame_id(frame), goal, self.edges)
