"""Read a recorded session message by message in log-time order, for replay. Readers are imported lazily:
``mcap`` + ``mcap-ros2-support`` for ``.mcap`` (the default), ``rosbags`` for ``.bag``, ``.db3`` and bag
folders."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ladpipe.errors import FormatError

__all__ = ["iter_messages"]


def _iter_mcap(path: Path, topics: list[str]) -> Iterator[tuple[str, int, Any]]:
    try:
        from mcap.exceptions import McapError
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory
    except ImportError as err:  # pragma: no cover - depends on the install
        raise FormatError(
            "reading .mcap needs mcap and mcap-ros2-support",
            path=path,
            fix="pip install 'ladpipe[runtime]' (the base install brings mcap and mcap-ros2-support)",
        ) from err
    try:
        with path.open("rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for _, channel, message, decoded in reader.iter_decoded_messages(
                topics=topics, log_time_order=True
            ):
                yield channel.topic, int(message.log_time), decoded
    except (McapError, ValueError, EOFError) as err:
        raise FormatError(
            f"cannot read the log: {err}", path=path, fix="check the file is a complete .mcap"
        ) from err


def _iter_rosbags(path: Path, topics: list[str]) -> Iterator[tuple[str, int, Any]]:
    try:
        from rosbags.highlevel import AnyReader
    except ImportError as err:  # pragma: no cover - depends on the install
        raise FormatError("reading ROS bags needs rosbags", path=path, fix="pip install rosbags") from err
    bag = path.parent if path.suffix == ".db3" else path
    try:
        with AnyReader([bag]) as reader:
            conns = [c for c in reader.connections if c.topic in topics]
            for conn, timestamp, raw in reader.messages(connections=conns):
                yield conn.topic, int(timestamp), reader.deserialize(raw, conn.msgtype)
    except Exception as err:  # rosbags raises many unrelated types; wrapped here at the boundary
        if isinstance(err, FormatError):
            raise
        raise FormatError(f"cannot read the log: {err}", path=path, fix="check the bag is complete") from err


def iter_messages(path: Path, topics: list[str]) -> Iterator[tuple[str, int, Any]]:
    """``(topic, log_time_ns, decoded message)`` for ``topics``, in log-time order."""
    if not path.exists():
        raise FormatError("log not found", path=path, fix="pass a .mcap, .bag, .db3 or ROS 2 bag folder")
    if path.suffix == ".mcap":
        return _iter_mcap(path, topics)
    return _iter_rosbags(path, topics)
