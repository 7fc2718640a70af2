"""Test logs written with rosbags' and mcap's own writers, and an independent reference decoder."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Bag2Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

GAZE = "std_msgs/Header header\nfloat32 yaw\nfloat32 pitch\nfloat32 confidence\nbool valid\n"
GAZE_TYPE = "ladpipe_msgs/msg/GazeEstimate"

Message = tuple[str, str, int, Any]  # topic, type, log time, message object


def store(ros1: bool = False) -> Typestore:
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    ts.register(get_types_from_msg(GAZE, GAZE_TYPE))
    if "tf2_msgs/msg/TFMessage" not in ts.fielddefs:
        ts.register(
            get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage")
        )
    return ts


def messages(ts: Typestore, n: int, seed: int = 0) -> list[Message]:
    """A mix like the wheelchair's: scans, twists, stamped twists, bool, gaze, tf, odometry."""
    T, rng = ts.types, np.random.default_rng(seed)
    ros1 = "seq" in [f[0] for f in ts.fielddefs["std_msgs/msg/Header"][1]]
    Time, V = T["builtin_interfaces/msg/Time"], T["geometry_msgs/msg/Vector3"]

    def header(t: int, frame: str) -> Any:
        kw = {"seq": t % 1000} if ros1 else {}
        return T["std_msgs/msg/Header"](**kw, stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id=frame)

    def twist(a: float) -> Any:
        return T["geometry_msgs/msg/Twist"](linear=V(x=a, y=0.0, z=-a), angular=V(x=0.0, y=1.5, z=a * 2))

    out: list[Message] = []
    for i in range(n):
        t = 1_700_000_000_000_000_000 + i * 20_000_000
        beams = 360 if i % 9 else 359
        out.append(
            (
                "/scan",
                "sensor_msgs/msg/LaserScan",
                t,
                T["sensor_msgs/msg/LaserScan"](
                    header=header(t - 3, "scanner_front_left" if i % 5 else "l"),
                    angle_min=-2.0,
                    angle_max=2.0,
                    angle_increment=0.011,
                    time_increment=0.0,
                    scan_time=0.1,
                    range_min=0.02,
                    range_max=5.6,
                    ranges=np.where(rng.random(beams) < 0.1, np.inf, rng.random(beams) * 5).astype(
                        np.float32
                    ),
                    intensities=np.zeros(0 if i % 4 else 3, np.float32),
                ),
            )
        )
        out.append(("/user/cmd_vel", "geometry_msgs/msg/Twist", t + 1, twist(float(rng.normal()))))
        out.append(
            (
                "/assist/cmd_vel",
                "geometry_msgs/msg/TwistStamped",
                t + 2,
                T["geometry_msgs/msg/TwistStamped"](header=header(t - 7, "base_link"), twist=twist(float(i))),
            )
        )
        out.append(
            ("/help_button", "std_msgs/msg/Bool", t + 3, T["std_msgs/msg/Bool"](data=bool(i % 3 == 0)))
        )
        out.append(
            (
                "/gaze",
                GAZE_TYPE,
                t + 4,
                T[GAZE_TYPE](
                    header=header(t, "eye"),
                    yaw=float(rng.normal()),
                    pitch=math.nan if i % 6 == 0 else 0.25,
                    confidence=float(rng.random()),
                    valid=i % 4 != 0,
                ),
            )
        )
        out.append(
            (
                "/odom",
                "nav_msgs/msg/Odometry",
                t + 5,
                T["nav_msgs/msg/Odometry"](
                    header=header(t, "odom"),
                    child_frame_id="base_link",
                    pose=T["geometry_msgs/msg/PoseWithCovariance"](
                        pose=T["geometry_msgs/msg/Pose"](
                            position=T["geometry_msgs/msg/Point"](x=float(i), y=2.0, z=0.0),
                            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.1, w=0.99),
                        ),
                        covariance=rng.random(36),
                    ),
                    twist=T["geometry_msgs/msg/TwistWithCovariance"](
                        twist=twist(0.5), covariance=np.zeros(36)
                    ),
                ),
            )
        )
        if i % 10 == 0:
            tfs = [
                T["geometry_msgs/msg/TransformStamped"](
                    header=header(t, "base_link"),
                    child_frame_id="s" * (k + 1),
                    transform=T["geometry_msgs/msg/Transform"](
                        translation=V(x=float(k), y=0.5, z=0.0),
                        rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                    ),
                )
                for k in range(i % 3)
            ]
            out.append(("/tf", "tf2_msgs/msg/TFMessage", t + 6, T["tf2_msgs/msg/TFMessage"](transforms=tfs)))
    return out


CAMERA = "/camera/image_raw"
COMPRESSED = "/camera/image_raw/compressed"


def camera_messages(ts: Typestore, seconds: float, *, width: int = 64, height: int = 48, rate_hz: float = 15.0,
                    seed: int = 0) -> list[Message]:
    """The wheelchair's mix (:func:`messages`, 50 Hz for ``seconds``) plus a camera: ``rgb8``
    ``sensor_msgs/msg/Image`` frames of random pixels (incompressible: the worst case for binary's overhead)
    at ``rate_hz`` and a ``CompressedImage`` at a third of it, interleaved by log time as a recorder writes
    them."""
    T, rng = ts.types, np.random.default_rng(seed)
    ros1 = "seq" in [f[0] for f in ts.fielddefs["std_msgs/msg/Header"][1]]
    out = messages(ts, round(seconds * 50), seed)
    start, period = 1_700_000_000_000_000_000, round(1e9 / rate_hz)
    for k in range(int(seconds * rate_hz)):
        t = start + k * period + 7
        kw = {"seq": k} if ros1 else {}
        header = T["std_msgs/msg/Header"](
            **kw, stamp=T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9), frame_id="camera"
        )
        pixels = rng.integers(0, 256, height * width * 3, dtype=np.uint8)
        out.append((CAMERA, "sensor_msgs/msg/Image", t, T["sensor_msgs/msg/Image"](
            header=header, height=height, width=width, encoding="rgb8", is_bigendian=0, step=width * 3,
            data=pixels)))
        if k % 3 == 0:
            blob = rng.integers(0, 256, int(rng.integers(100, 900)), dtype=np.uint8)
            out.append((COMPRESSED, "sensor_msgs/msg/CompressedImage", t + 1, T["sensor_msgs/msg/CompressedImage"](
                header=header, format="jpeg", data=blob)))
    out.sort(key=lambda m: m[2])
    return out


def _ros2_def(ts: Typestore, typ: str) -> str:
    return ts.generate_msgdef(typ, ros_version=2)[0]


def write_mcap(
    path: Path,
    ts: Typestore,
    msgs: list[Message],
    *,
    compression: str = "zstd",
    chunked: bool = True,
    index: bool = True,
    summary: bool = True,
    chunk_size: int = 64 << 10,
) -> Path:
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[
        compression
    ]
    with path.open("wb") as f:
        w = McapWriter(
            f,
            compression=comp,
            use_chunking=chunked,
            chunk_size=chunk_size,
            index_types=IndexType.ALL if index else IndexType.NONE,
            use_summary_offsets=summary,
            repeat_channels=summary,
            repeat_schemas=summary,
            use_statistics=summary,
        )
        w.start("ros2", "ladpipe-test")
        ids: dict[str, int] = {}
        for topic, typ, t, msg in msgs:
            if topic not in ids:
                sid = w.register_schema(typ, "ros2msg", _ros2_def(ts, typ).encode())
                ids[topic] = w.register_channel(topic, "cdr", sid)
            w.add_message(ids[topic], log_time=t, data=bytes(ts.serialize_cdr(msg, typ)), publish_time=t)
        w.finish()  # type: ignore[no-untyped-call]
    return path


def _write_each(w: Any, ts: Typestore, msgs: list[Message], serialize: Any) -> None:
    """Every message through a rosbags writer (ROS 1 or ROS 2: the same connection and write calls), one
    connection per topic."""
    conns: dict[str, Any] = {}
    for topic, typ, t, msg in msgs:
        if topic not in conns:
            conns[topic] = w.add_connection(topic, typ, typestore=ts)
        w.write(conns[topic], t, bytes(serialize(msg, typ)))


def write_bag(path: Path, ts: Typestore, msgs: list[Message], *, compression: str = "none") -> Path:
    w = Bag1Writer(path)
    if compression != "none":
        w.set_compression(Bag1Writer.CompressionFormat[compression.upper()])
    w.chunk_threshold = 64 << 10
    with w:
        _write_each(w, ts, msgs, ts.serialize_ros1)
    return path


def _bag12_record(fields: dict[str, bytes], data: bytes = b"") -> bytes:
    head = b""
    for key, value in fields.items():
        item = key.encode() + b"=" + value
        head += len(item).to_bytes(4, "little") + item
    return len(head).to_bytes(4, "little") + head + len(data).to_bytes(4, "little") + data


def write_bag12(path: Path, ts: Typestore, msgs: list[Message], *, index: bool = True) -> Path:
    """A ROS bag in format 1.2 (``#ROSRECORD V1.2``, 2009-2010), written by hand after the format's spec.

    A file header (op 3) padded to 4 KiB, one definition record (op 1) before each topic's first message,
    message records (op 2) with topic, md5, type and receipt time, then the index (op 4) per topic, to
    which the file header points (``index=False``: index_pos 0, as a recorder that died leaves it).
    """
    body = bytearray()
    start = len(b"#ROSRECORD V1.2\n") + len(_bag12_record({"index_pos": b"\0" * 8, "op": b"\x03"}, b" " * 4066))
    seen: dict[str, tuple[str, str]] = {}
    where: dict[str, list[tuple[int, int]]] = {}
    for topic, typ, t, msg in msgs:
        name = typ.replace("/msg/", "/")
        if topic not in seen:
            text, md5 = ts.generate_msgdef(typ, ros_version=1)
            seen[topic] = (name, md5)
            fields = {"def": text.encode(), "md5": md5.encode(), "op": b"\x01", "topic": topic.encode()}
            body += _bag12_record(fields | {"type": name.encode()})
        where.setdefault(topic, []).append((t, start + len(body)))
        sec, nsec = divmod(t, 10**9)
        fields = {
            "md5": seen[topic][1].encode(),
            "nsec": nsec.to_bytes(4, "little"),
            "op": b"\x02",
            "sec": sec.to_bytes(4, "little"),
            "topic": topic.encode(),
            "type": name.encode(),
        }
        body += _bag12_record(fields, bytes(ts.serialize_ros1(msg, typ)))
    index_pos = start + len(body)
    if index:
        for topic, entries in where.items():
            data = b"".join(
                (t // 10**9).to_bytes(4, "little") + (t % 10**9).to_bytes(4, "little") + pos.to_bytes(8, "little")
                for t, pos in entries
            )
            fields = {
                "count": len(entries).to_bytes(4, "little"),
                "op": b"\x04",
                "topic": topic.encode(),
                "type": seen[topic][0].encode(),
                "ver": (0).to_bytes(4, "little"),
            }
            body += _bag12_record(fields, data)
    header = _bag12_record(
        {"index_pos": (index_pos if index else 0).to_bytes(8, "little"), "op": b"\x03"}, b" " * 4066
    )
    path.write_bytes(b"#ROSRECORD V1.2\n" + header + bytes(body))
    return path


def write_rosbag2(path: Path, ts: Typestore, msgs: list[Message], *, storage: str = "sqlite3") -> Path:
    plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
    with Bag2Writer(path, version=9, storage_plugin=plugin) as w:
        _write_each(w, ts, msgs, ts.serialize_cdr)
    return path


def to_py(value: Any) -> Any:
    """A rosbags message as plain Python (dataclass -> dict, ndarray -> list): the reference."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {
            f.name.rstrip("_")
            if f.name.endswith("_") and f.name[:-1] in ("from", "class")
            else f.name: to_py(getattr(value, f.name))
            for f in dataclasses.fields(value)
            if f.name != "__msgtype__"
        }
    if isinstance(value, np.ndarray) and value.dtype == np.uint8:
        return value.tobytes()  # byte arrays ingest as binary
    if isinstance(value, np.ndarray):
        return [to_py(v) for v in value.tolist()]
    if isinstance(value, list):
        return [to_py(v) for v in value]
    return value


def same(a: Any, b: Any, path: str = "") -> Iterator[str]:
    """Differences between two plain values, NaN equal to NaN, float32 compared as float32."""
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            yield f"{path}: keys {sorted(a)} != {sorted(b)}"
            return
        for k in a:
            yield from same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            yield f"{path}: length {len(a)} != {len(b)}"
            return
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            yield from same(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        if not (a == b or (math.isnan(a) and math.isnan(b))):
            yield f"{path}: {a} != {b}"
    elif a != b or type(a) is not type(b):
        yield f"{path}: {a!r} != {b!r}"


Check = Callable[[Path], None]
