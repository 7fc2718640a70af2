"""What ``ladpipe replay`` saw, written down: every tick as Parquet, and the log annotated with the policy's output.

``write_ticks``: one row per tick (its time, each input's age, the command sent, the model's own output and std
per target, assisted or the fallback reason, the help state, the demonstrator's command at the tick and in
reaction to it, and whether that command reacted to exactly the chair's inputs). ``write_annotated_mcap``: every
message of the log, copied byte for byte through the readers ingest uses (``ladpipe.ingest.formats.open_log``;
ROS 1 messages stay ROS 1, CDR stays CDR), plus what the ROS 2 node publishes on the chair
(``/assist_policy/cmd_vel`` as ``geometry_msgs/msg/Twist``, ``/assist_policy/fallback`` as ``std_msgs/msg/String``,
empty while assisting) at each tick's time on the log's clock, so the policy's output opens beside the scans in
Foxglove or any MCAP viewer. Both are written to a temporary path and renamed. pyarrow for the first (the base
install has it), the ``mcap`` writer for the second (the lab install).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

from ladpipe.errors import UsageError
from ladpipe.io import atomic_path

if TYPE_CHECKING:
    from ladpipe.runtime.observation import Prediction

__all__ = ["COMMAND_TOPIC", "FALLBACK_TOPIC", "Tick", "write_annotated_mcap", "write_ticks"]

#: The topics the ROS 2 node (examples/ros2_assist_node.py) publishes on, and their types.
COMMAND_TOPIC = ("/assist_policy/cmd_vel", "geometry_msgs/msg/Twist")
FALLBACK_TOPIC = ("/assist_policy/fallback", "std_msgs/msg/String")

_AGES = ("scans", "gaze", "user_cmd")
_COMPONENTS = (("lin", 0), ("ang", 1))


class Tick(NamedTuple):
    """What replay saw at one tick: the observation's input ages, the prediction, the help state and the
    demonstrator's command at the tick and in reaction to it (at the tick plus its delay)."""

    t_ns: int
    ages: dict[str, int | None]
    prediction: Prediction
    latency_ns: int
    help: bool
    at_tick: tuple[float, float] | None
    in_reaction: tuple[float, float] | None
    #: Whether ``in_reaction`` reacted to exactly the input messages the chair acted on (else it is the
    #: command that reacted to the most of them: no command did to all).
    exact: bool = False


def write_ticks(path: Path, targets: Sequence[str], ticks: Sequence[Tick]) -> Path:
    """Every tick of a replay as one Parquet row (see the module docstring); returns ``path``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    def ref(value: tuple[float, float] | None, k: int) -> float | None:
        return None if value is None else float(value[k])

    cols: dict[str, pa.Array] = {
        "t_ns": pa.array([tk.t_ns for tk in ticks], pa.int64()),
        **{f"age_{r}_ns": pa.array([tk.ages.get(r) for tk in ticks], pa.int64()) for r in _AGES},
        "linear": pa.array([tk.prediction.linear for tk in ticks], pa.float64()),
        "angular": pa.array([tk.prediction.angular for tk in ticks], pa.float64()),
        "assisted": pa.array([tk.prediction.assisted for tk in ticks], pa.bool_()),
        "fallback": pa.array([tk.prediction.fallback for tk in ticks], pa.string()),
        "clamped": pa.array([tk.prediction.clamped for tk in ticks], pa.bool_()),
        "help": pa.array([tk.help for tk in ticks], pa.bool_()),
        "reaction_exact": pa.array([tk.exact for tk in ticks], pa.bool_()),
        "latency_ns": pa.array([tk.latency_ns for tk in ticks], pa.int64()),
    }
    for t in targets:
        cols[f"model_{t}"] = pa.array([(tk.prediction.model or {}).get(t) for tk in ticks], pa.float64())
        cols[f"std_{t}"] = pa.array([(tk.prediction.std or {}).get(t) for tk in ticks], pa.float64())
    for name, k in _COMPONENTS:
        cols[f"demonstrator_{name}_at_tick"] = pa.array([ref(tk.at_tick, k) for tk in ticks], pa.float64())
        cols[f"demonstrator_{name}_in_reaction"] = pa.array([ref(tk.in_reaction, k) for tk in ticks], pa.float64())
    table = pa.table(cols)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")
    return path


def _policy_messages(ticks: Sequence[Tick]) -> Iterator[tuple[int, int, bytes]]:
    """``(log_time_ns, 0 | 1, cdr)``: the command (0) and the fallback reason (1) of each tick."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    twist, vector, text = (store.types[n] for n in (COMMAND_TOPIC[1], "geometry_msgs/msg/Vector3", FALLBACK_TOPIC[1]))
    for tk in ticks:
        p = tk.prediction
        lin = p.linear if math.isfinite(p.linear) else 0.0
        ang = p.angular if math.isfinite(p.angular) else 0.0
        cmd = twist(linear=vector(x=lin, y=0.0, z=0.0), angular=vector(x=0.0, y=0.0, z=ang))
        yield tk.t_ns, 0, bytes(store.serialize_cdr(cmd, COMMAND_TOPIC[1]))
        yield tk.t_ns, 1, bytes(store.serialize_cdr(text(data=p.fallback or ""), FALLBACK_TOPIC[1]))


def _schema_encoding(conn: Any) -> tuple[str, str]:
    """The MCAP schema and message encodings of a reader's connection."""
    if conn.encoding == "ros1":
        return "ros1msg", "ros1"
    return ("ros2idl" if conn.msgdef_format == "idl" else "ros2msg"), "cdr"


def write_annotated_mcap(path: Path, log: Path, ticks: Sequence[Tick]) -> Path:
    """The log's messages plus the policy's output at each tick (see the module docstring); returns ``path``."""
    try:
        from mcap.writer import CompressionType, Writer
    except ImportError as err:
        raise UsageError(
            "writing an annotated MCAP needs the mcap package",
            path=path,
            fix="pip install 'ladpipe[pipeline]' (or mcap), or leave out --mcap",
        ) from err
    from rosbags.typesys import Stores, get_typestore

    from ladpipe.ingest.formats import open_log

    store = get_typestore(Stores.ROS2_HUMBLE)
    ours = sorted(_policy_messages(ticks))
    source = open_log(log)
    try:
        with atomic_path(path) as tmp, tmp.open("wb") as fh:
            w = Writer(fh, compression=CompressionType.ZSTD)
            w.start(profile="ros2", library="ladpipe replay")
            policy_channels = []
            for topic, msgtype in (COMMAND_TOPIC, FALLBACK_TOPIC):
                msgdef = store.generate_msgdef(msgtype, ros_version=2)[0]
                schema = w.register_schema(msgtype, "ros2msg", msgdef.encode())
                policy_channels.append(w.register_channel(topic, "cdr", schema))
            channels: dict[int, int] = {}
            k = 0

            def flush(until: int | None) -> None:
                nonlocal k
                while k < len(ours) and (until is None or ours[k][0] <= until):
                    t, which, data = ours[k]
                    w.add_message(policy_channels[which], log_time=t, data=data, publish_time=t)
                    k += 1

            for raw in source.batches():
                batch = raw.sort()
                conns = source.connections
                buf = batch.buf
                for cid, t, start, length in zip(batch.conn.tolist(), batch.time.tolist(), batch.start.tolist(),
                                                 batch.length.tolist(), strict=True):
                    if cid not in channels:
                        conn = conns[cid]
                        schema_enc, msg_enc = _schema_encoding(conn)
                        schema = w.register_schema(conn.msgtype, schema_enc, conn.msgdef.encode())
                        channels[cid] = w.register_channel(conn.topic, msg_enc, schema)
                    flush(t)
                    w.add_message(channels[cid], log_time=t, data=bytes(buf[start:start + length]), publish_time=t)
            flush(None)
            w.finish()  # type: ignore[no-untyped-call]
    finally:
        source.close()
    return path
