"""Scanner mount poses from ``/tf_static``: each scanner frame's planar pose (x, y, yaw) in the base frame."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from ladpipe.errors import DataError, FormatError

__all__ = ["Pose2D", "mount_poses", "quaternion_yaw", "read_tf_static"]


@dataclass(frozen=True)
class Pose2D:
    """A planar rigid transform: child frame's origin and heading in the parent frame."""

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


def quaternion_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rotation about z) of a unit quaternion."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def read_tf_static(path: Path) -> dict[str, tuple[str, Pose2D]]:
    """``child_frame -> (parent_frame, pose)`` from every transform in a TFMessage table (last one wins)."""
    try:
        rows: list[Any] = pq.read_table(path, columns=["transforms"]).column(0).to_pylist()
    except (OSError, KeyError, ValueError) as err:
        raise FormatError(
            f"cannot read /tf_static transforms: {err}",
            path=path,
            fix="rerun `ladpipe ingest`; the table needs a 'transforms' list column",
        ) from err
    edges: dict[str, tuple[str, Pose2D]] = {}
    for transforms in rows:
        for tf in transforms or []:
            try:
                parent = str(tf["header"]["frame_id"]).lstrip("/")
                child = str(tf["child_frame_id"]).lstrip("/")
                t, q = tf["transform"]["translation"], tf["transform"]["rotation"]
                pose = Pose2D(
                    float(t["x"]),
                    float(t["y"]),
                    quaternion_yaw(float(q["x"]), float(q["y"]), float(q["z"]), float(q["w"])),
                )
            except (KeyError, TypeError) as err:
                raise FormatError(
                    f"malformed transform in /tf_static: missing {err}",
                    path=path,
                    fix="each transform needs header.frame_id, child_frame_id, transform",
                ) from err
            edges[child] = (parent, pose)
    return edges


def mount_poses(
    edges: dict[str, tuple[str, Pose2D]], frames: list[str], base_frame: str, *, path: Path, session: str
) -> dict[str, Pose2D]:
    """Each frame's pose in ``base_frame``, following the tf tree through intermediate frames."""
    out: dict[str, Pose2D] = {}
    for frame in frames:
        pose, cur, seen = Pose2D(0.0, 0.0, 0.0), frame.lstrip("/"), set()
        while cur != base_frame:
            if cur not in edges or cur in seen:
                raise DataError(
                    f"session {session!r}: no static transform from {base_frame!r} to scanner frame "
                    f"{frame!r} (known frames: {', '.join(sorted(edges)) or 'none'})",
                    path=path,
                    fix="record /tf_static with the scanner mounts, or set scan.base_frame in the protocol",
                )
            seen.add(cur)
            parent, edge = edges[cur]
            pose = edge.compose(pose)
            cur = parent
        out[frame] = pose
    return out
