"""Log writers: MCAP (ROS 2 CDR, default), ROS 1 ``.bag`` and ROS 2 ``.db3`` bag folders.

Each writer takes ``(log_time_ns, topic, message)`` records in log-time order and writes them atomically (a
temporary file or folder renamed over the destination only on success). Output is deterministic: no wall-clock
times, fixed MCAP profile and library fields. The session truth goes into MCAP metadata (``ladpipe.sim``) and
ROS 2 ``custom_data``; ROS 1 bags have no metadata record, so there it lives only in sessions.yaml.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Bag2Writer

from ladpipe import __version__
from ladpipe.io import atomic_path
from ladpipe.sim.ros import Topic, ros1_typestore, ros2_typestore

__all__ = ["FORMATS", "log_name", "write_log"]

FORMATS = ("mcap", "bag", "db3")
#: ROS 2 QoS profile for latched /tf_static (transient local), as `ros2 bag record` writes it.
LATCHED_QOS = (
    "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 1\n  deadline:\n    sec: 2147483647\n"
    "    nsec: 4294967295\n  lifespan:\n    sec: 2147483647\n    nsec: 4294967295\n  liveliness: 1\n"
    "  liveliness_lease_duration:\n    sec: 2147483647\n    nsec: 4294967295\n"
    "  avoid_ros_namespace_conventions: false"
)
Record = tuple[int, str, Any]


def log_name(session: str, fmt: str) -> str:
    """The log's file (or folder) name for a session."""
    return {"mcap": f"{session}.mcap", "bag": f"{session}.bag", "db3": session}[fmt]


def write_log(dest: Path, fmt: str, topics: list[Topic], records: Iterable[Record], metadata: dict[str, str]) -> Path:
    """Write ``records`` to ``dest`` in ``fmt``; returns ``dest``."""
    if fmt == "mcap":
        with atomic_path(dest) as tmp:
            _write_mcap(tmp, topics, records, metadata)
            tmp.chmod(0o644)
    elif fmt == "bag":
        with atomic_path(dest) as tmp:
            tmp.unlink()
            _write_bag1(tmp, topics, records)
            tmp.chmod(0o644)
    elif fmt == "db3":
        _write_db3_atomic(dest, topics, records, metadata)
    else:
        raise ValueError(f"unknown format {fmt!r}")
    return dest


def _write_mcap(path: Path, topics: list[Topic], records: Iterable[Record], metadata: dict[str, str]) -> None:
    store = ros2_typestore()
    with path.open("wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library=f"ladpipe.sim {__version__}")
        channels: dict[str, int] = {}
        schemas: dict[str, int] = {}
        for t in topics:
            if t.msgtype not in schemas:
                msgdef, _ = store.generate_msgdef(t.msgtype, ros_version=2)
                schemas[t.msgtype] = w.register_schema(t.msgtype, "ros2msg", msgdef.encode())
            meta = {"offered_qos_profiles": LATCHED_QOS} if t.latched else {}
            channels[t.name] = w.register_channel(t.name, "cdr", schemas[t.msgtype], meta)
        types = {t.name: t.msgtype for t in topics}
        seq: dict[str, int] = dict.fromkeys(channels, 0)
        for log_ns, topic, msg in records:
            data = store.serialize_cdr(msg, types[topic])
            w.add_message(channels[topic], log_time=log_ns, data=bytes(data), publish_time=log_ns, sequence=seq[topic])
            seq[topic] += 1
        w.add_metadata("ladpipe.sim", metadata)
        w.finish()  # type: ignore[no-untyped-call]


def _write_bag1(path: Path, topics: list[Topic], records: Iterable[Record]) -> None:
    store2, store1 = ros2_typestore(), ros1_typestore()
    w = Bag1Writer(path)
    w.set_compression(Bag1Writer.CompressionFormat.LZ4)
    with w:
        conns = {}
        for t in topics:
            msgdef, md5 = store1.generate_msgdef(t.msgtype)
            conns[t.name] = w.add_connection(
                t.name,
                t.msgtype,
                msgdef=msgdef,
                md5sum=md5,
                callerid="/ladpipe_sim",
                latching=1 if t.latched else None,
            )
        types = {t.name: t.msgtype for t in topics}
        for log_ns, topic, msg in records:
            typ = types[topic]  # Humble CDR -> ROS 1 wire format (adds Header.seq = 0)
            w.write(conns[topic], log_ns, store2.cdr_to_ros1(store2.serialize_cdr(msg, typ), typ))


def _write_db3_atomic(dest: Path, topics: list[Topic], records: Iterable[Record], metadata: dict[str, str]) -> None:
    dest.parent.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent))
    try:
        bag = scratch / dest.name
        store = ros2_typestore()
        w = Bag2Writer(bag, version=9, storage_plugin=StoragePlugin.SQLITE3)
        for k, v in metadata.items():
            w.set_custom_data(k, v)
        with w:
            conns = {t.name: w.add_connection(t.name, t.msgtype, typestore=store) for t in topics}
            types = {t.name: t.msgtype for t in topics}
            for log_ns, topic, msg in records:
                w.write(conns[topic], log_ns, store.serialize_cdr(msg, types[topic]))
        old = scratch / ".old"
        if dest.exists():
            dest.replace(old)
        bag.replace(dest)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
