"""Hand-built ingested sessions (the ingest stage's Parquet layout, written with pyarrow) for sync/dataset
tests.

The chair sits still at the odom origin inside a rectangular room, so every scanner's ranges (and the
merged scan's
ground truth) follow from ray-box intersections. Signals are simple functions of time, so resampled values
can be
checked exactly.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

T0_NS = 1_700_000_000_000_000_000
HEADER = pa.struct(
    [("stamp", pa.struct([("sec", pa.int32()), ("nanosec", pa.uint32())])), ("frame_id", pa.string())]
)
VEC3 = pa.struct([("x", pa.float64()), ("y", pa.float64()), ("z", pa.float64())])
QUAT = pa.struct([("x", pa.float64()), ("y", pa.float64()), ("z", pa.float64()), ("w", pa.float64())])
TWIST = pa.struct([("linear", VEC3), ("angular", VEC3)])
#: Hokuyo-like scanners (topic, frame, mount x, y, yaw).
SCANNERS = (
    ("/scan_front_left", "scanner_front_left", 0.35, 0.25, math.pi / 4),
    ("/scan_front_right", "scanner_front_right", 0.35, -0.25, -math.pi / 4),
    ("/scan_back", "scanner_back", -0.35, 0.0, math.pi),
)
BEAMS = 682
ANGLE_MIN = -math.radians(120.0)
ANGLE_INC = math.radians(240.0) / (BEAMS - 1)
RANGE_MIN, RANGE_MAX = 0.02, 5.6
#: Room walls (base frame): x in [-ROOM_BACK, ROOM_FRONT], y in [-ROOM_RIGHT, ROOM_LEFT].
ROOM = (3.0, 2.0, 1.5, 2.5)  # front, back, left, right


def key(topic: str) -> str:
    return topic.lstrip("/").replace("/", "__")


def box_range(
    ox: float, oy: float, theta: np.ndarray, room: tuple[float, float, float, float] = ROOM
) -> np.ndarray:
    """Distance from (ox, oy) along angle theta to the room's walls."""
    front, back, left, right = room
    c, s = np.cos(theta), np.sin(theta)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(c > 0, (front - ox) / c, np.where(c < 0, (-back - ox) / c, np.inf))
        ty = np.where(s > 0, (left - oy) / s, np.where(s < 0, (-right - oy) / s, np.inf))
    return np.minimum(tx, ty)


def header(stamps: np.ndarray, frame: str) -> pa.Array:
    return pa.array(
        [
            {"stamp": {"sec": int(t // 1_000_000_000), "nanosec": int(t % 1_000_000_000)}, "frame_id": frame}
            for t in stamps
        ],
        HEADER,
    )


def twist(lin: np.ndarray, ang: np.ndarray) -> pa.Array:
    return pa.array(
        [
            {"linear": {"x": float(a), "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": float(b)}}
            for a, b in zip(lin, ang, strict=True)
        ],
        TWIST,
    )


def write_topic(
    folder: Path, topic: str, log: np.ndarray, stamp: np.ndarray | None, cols: dict[str, pa.Array]
) -> dict[str, Any]:
    arrays = {
        "log_time_ns": pa.array(log, pa.int64()),
        "stamp_ns": pa.array(stamp, pa.int64()) if stamp is not None else pa.nulls(len(log), pa.int64()),
    }
    arrays.update(cols)
    pq.write_table(pa.table(arrays), folder / f"{key(topic)}.parquet")
    return {
        "key": key(topic),
        "type": "",
        "count": len(log),
        "first_ns": int(log[0]) if len(log) else None,
        "last_ns": int(log[-1]) if len(log) else None,
        "file": f"{key(topic)}.parquet",
    }


def ticks(rate: float, seconds: float, offset_s: float = 0.0) -> np.ndarray:
    n = int(seconds * rate)
    return T0_NS + np.rint((offset_s + np.arange(n) / rate) * 1e9).astype(np.int64)


def ang_user(t_ns: np.ndarray) -> np.ndarray:
    return np.round(((t_ns - T0_NS) / 1e9) % 7.0, 6)


def ang_assist(t_ns: np.ndarray) -> np.ndarray:
    return -np.round(((t_ns - T0_NS) / 1e9) % 5.0, 6)


@dataclass
class SessionSpec:
    """What to write; defaults give a clean 20 s session."""

    name: str = "s1"
    course: str = "A"
    role: str = "train"
    day: int = 1
    track: str | None = None
    lap: int | None = None
    seconds: float = 20.0
    gaze_bad: Callable[[np.ndarray], np.ndarray] = lambda t: np.zeros(t.shape, bool)
    gaze_drop: Callable[[np.ndarray], np.ndarray] = lambda t: np.zeros(t.shape, bool)
    help_on: Callable[[np.ndarray], np.ndarray] = lambda t: ((t - T0_NS) // 2_000_000_000) % 3 == 0
    remote_offset_ns: int = 0
    remote_drift: float = 0.0
    latency_ns: int = 2_000_000
    omit: tuple[str, ...] = ()
    sim: dict[str, Any] = field(default_factory=dict)


def write_session(root: Path, spec: SessionSpec) -> Path:
    """Write ``root/<name>/`` with every simulator topic and an ingest.json."""
    folder = root / spec.name
    folder.mkdir(parents=True, exist_ok=True)
    topics: dict[str, Any] = {}
    lat = spec.latency_ns
    s = spec.seconds

    def put(topic: str, log: np.ndarray, stamp: np.ndarray | None, cols: dict[str, pa.Array]) -> None:
        if topic not in spec.omit:
            topics[topic] = write_topic(folder, topic, log, stamp, cols)

    tf_rows = [
        [
            {
                "header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "base_link"},
                "child_frame_id": frame,
                "transform": {
                    "translation": {"x": x, "y": y, "z": 0.3},
                    "rotation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)},
                },
            }
            for _, frame, x, y, yaw in SCANNERS
        ]
    ]
    tf_type = pa.list_(
        pa.struct(
            [
                ("header", HEADER),
                ("child_frame_id", pa.string()),
                ("transform", pa.struct([("translation", VEC3), ("rotation", QUAT)])),
            ]
        )
    )
    put("/tf_static", np.array([T0_NS], np.int64), None, {"transforms": pa.array(tf_rows, tf_type)})
    beam = ANGLE_MIN + ANGLE_INC * np.arange(BEAMS)
    for k, (topic, frame, x, y, yaw) in enumerate(SCANNERS):
        stamp = ticks(10.0, s, 0.013 * (k + 1))
        r = box_range(x, y, yaw + beam).astype(np.float32)
        r = np.where(r > RANGE_MAX, np.float32(np.inf), r)
        r[:5] = np.nan  # the chair's footprint
        put(
            topic,
            stamp + lat,
            stamp,
            {
                "header": header(stamp, frame),
                "angle_min": pa.array([ANGLE_MIN] * len(stamp), pa.float32()),
                "angle_max": pa.array([-ANGLE_MIN] * len(stamp), pa.float32()),
                "angle_increment": pa.array([ANGLE_INC] * len(stamp), pa.float32()),
                "range_min": pa.array([RANGE_MIN] * len(stamp), pa.float32()),
                "range_max": pa.array([RANGE_MAX] * len(stamp), pa.float32()),
                "ranges": pa.array([r] * len(stamp), pa.list_(pa.float32())),
            },
        )
    g = ticks(30.0, s, 0.005)
    keep = ~spec.gaze_drop(g)
    g = g[keep]
    bad = spec.gaze_bad(g)
    yaw_g = np.where(bad, np.nan, np.sin((g - T0_NS) / 1e9))
    put(
        "/gaze",
        g + lat,
        g,
        {
            "header": header(g, "camera"),
            "yaw": pa.array(yaw_g, pa.float32()),
            "pitch": pa.array(np.zeros(g.size), pa.float32()),
            "confidence": pa.array(np.where(bad, 0.1, 0.9), pa.float32()),
            "valid": pa.array(~bad),
        },
    )
    u = ticks(50.0, s, 0.002)
    tu = twist(np.full(u.size, 0.5), ang_user(u))
    put("/user/cmd_vel", u + lat, None, {"linear": tu.field("linear"), "angular": tu.field("angular")})
    a = ticks(50.0, s, 0.004)
    remote = a + spec.remote_offset_ns + np.rint(spec.remote_drift * (a - T0_NS)).astype(np.int64)
    put(
        "/assist/cmd_vel",
        a + lat,
        remote,
        {"header": header(remote, "remote"), "twist": twist(np.full(a.size, 0.4), ang_assist(a))},
    )
    h = ticks(10.0, s, 0.007)
    put("/help_button", h + lat, None, {"data": pa.array(spec.help_on(h))})
    j = ticks(50.0, s, 0.006)
    tw = twist(np.full(j.size, 0.3), ang_user(j) * 0.5)
    put("/cmd_vel", j + lat, None, {"linear": tw.field("linear"), "angular": tw.field("angular")})
    o = ticks(50.0, s, 0.008)
    pose = pa.array(
        [
            {
                "pose": {
                    "position": {"x": 0.0, "y": 0.0, "z": 0.0},
                    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                }
            }
        ]
        * o.size,
        pa.struct([("pose", pa.struct([("position", VEC3), ("orientation", QUAT)]))]),
    )
    put(
        "/odom",
        o + lat,
        o,
        {"header": header(o, "odom"), "child_frame_id": pa.array(["base_link"] * o.size), "pose": pose},
    )
    keys = {
        "session": spec.name,
        "course": spec.course,
        "day": spec.day,
        "driver": "d1",
        "demonstrator": "m1",
        "role": spec.role,
        "track": spec.track,
        "lap": spec.lap,
    }
    if spec.sim:
        keys["sim"] = spec.sim
    doc = {
        "session": spec.name,
        "keys": keys,
        "source": {"path": "hand-built"},
        "complete": True,
        "warnings": [],
        "topics": topics,
    }
    (folder / "ingest.json").write_text(json.dumps(doc), encoding="utf-8")
    return folder
