"""Test helpers for the simulator: a short config, and reading a log back with rosbags' AnyReader."""

from __future__ import annotations

import dataclasses
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader

from ladpipe.sim import SimConfig, ros2_typestore

#: Short but real: test tracks capped at 45 s.
SHORT = dataclasses.replace(SimConfig(), plan=dataclasses.replace(SimConfig().plan, track_timeout_s=45.0))


def stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def read_log(path: Path) -> dict[str, list[tuple[int, Any]]]:
    """``topic -> [(log_time_ns, message)]`` in log order."""
    out: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    with AnyReader([path], default_typestore=ros2_typestore()) as reader:
        for conn, t, raw in reader.messages():
            out[conn.topic].append((t, reader.deserialize(raw, conn.msgtype)))
    return dict(out)


def yaw_of(q: Any) -> float:
    return 2.0 * math.atan2(float(q.z), float(q.w))


def times(msgs: list[tuple[int, Any]]) -> np.ndarray[Any, np.dtype[np.int64]]:
    return np.array([t for t, _ in msgs], dtype=np.int64)
