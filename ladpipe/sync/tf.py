"""Scanner mount poses from the ingested ``/tf_static`` (and ``/tf``) tables: each scanner frame's planar pose
(x, y, yaw) in the base frame. The maths and the frame-id rule are :mod:`ladpipe.runtime.frames`, which replay
uses on the chair; this module reads the tables and turns a broken chain into a one-line error."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from ladpipe.errors import DataError, FormatError
from ladpipe.runtime.frames import BrokenChainError, Pose2D, TfTree

__all__ = ["Pose2D", "mount_poses", "read_transforms"]


def read_transforms(paths: list[Path]) -> TfTree:
    """The TF tree of TFMessage tables, in order: an edge from an earlier table (``/tf_static`` first) is
    kept; within a table the last transform of an edge wins."""
    tree = TfTree()
    for path in paths:
        try:
            rows: list[Any] = pq.read_table(path, columns=["transforms"]).column(0).to_pylist()
        except (OSError, KeyError, ValueError) as err:
            raise FormatError(
                f"cannot read TF transforms: {err}",
                path=path,
                fix="rerun `ladpipe ingest`; the table needs a 'transforms' list column",
            ) from err
        table = TfTree()
        try:
            for transforms in rows:
                table.add(transforms or [])
        except (KeyError, TypeError) as err:
            raise FormatError(
                f"malformed transform: missing {err}",
                path=path,
                fix="each transform needs header.frame_id, child_frame_id, transform",
            ) from err
        for child, edge in table.edges.items():
            tree.edges.setdefault(child, edge)
    return tree


def mount_poses(tree: TfTree, frames: list[str], base_frame: str, *, path: Path, session: str) -> dict[str, Pose2D]:
    """Each frame's pose in ``base_frame``, following the tf tree through intermediate frames."""
    out: dict[str, Pose2D] = {}
    for frame in frames:
        try:
            out[frame] = tree.pose(frame, base_frame)
        except BrokenChainError as err:
            raise DataError(
                f"session {session!r}: no transform from {err.base!r} to scanner frame {frame!r} "
                f"(known frames: {', '.join(err.known) or 'none'})",
                path=path,
                fix="record /tf_static with the scanner mounts, or set scan.base_frame in the protocol",
            ) from err
    return out
