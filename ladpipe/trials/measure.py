"""One recorded trial measured from its log: the figures Table II is built from.

A trial is a session with a ``condition`` in its sessions.yaml. Its log is read through the one front door
(:class:`ladpipe.ingest.messages.LogMessages`, so a trial is decoded exactly as ``ladpipe ingest`` would) and its
streams are loaded as the sync stage loads them (:func:`ladpipe.sync.session.load_session`: the protocol's
clock, field defaults by message type and its own mappings, scanner mounts from ``/tf_static`` or
``scan: mounts:``). The protocol's ``trials`` section (:class:`ladpipe.protocol.Trials`) says what marks the
start and the finish and which topics record collisions, safety stops and the policy's fallbacks.

Figures, over the trial from its start to its finish:

- ``completion_s``: finish minus start (``None`` where the finish was never reached, or had been recorded for
  the protocol's ``timeout_s`` by then: the trial was stopped);
- ``path_m``: the length of the odometry's path;
- ``clearance_min_m`` / ``clearance_mean_m``: the nearest return of the merged scan (360 beams from the base
  frame's origin, :func:`ladpipe.sync.session.merged_scans`) at each tick of the protocol's grid: its minimum
  and its mean;
- ``safety_stops``, ``collisions``: rising edges of the protocol's safety-stop and collision topics (``None``
  where the protocol names none or the log lacks it);
- ``help_requests``: rising edges of the help role;
- ``fallbacks`` / ``help_ticks``: the policy's ticks that fell back while help was held, of all its ticks
  while help was held (``None`` without a fallback topic in the log);
- ``jerk_rms``: the root mean square of the angular command's jerk (its second difference on the grid, the
  command sampled as the chair samples it: the latest message at or before each tick, at most its maximum
  age old), of the command ``jerk_topic`` names: the executed joint command, or the user's where the protocol
  has none.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from ladpipe.arrays import F64, I64, Bools
from ladpipe.errors import DataError, LadpipeError
from ladpipe.protocol import Flag, Marker, Protocol
from ladpipe.runtime.frames import TF_TOPICS, quaternion_yaw
from ladpipe.runtime.sampling import latest_at_or_before
from ladpipe.sessions import Session
from ladpipe.sync.ingested import IngestedSession, read_fields

__all__ = ["TrialFigures", "command_role", "measure_trial"]


#: Roles a trial's figures read (what load_session loads for them); the demonstrator's and gaze are not needed.
_ROLES = ("scans", "tf_static", "odom", "help", "joint_cmd", "user_cmd")


@dataclass(frozen=True)
class TrialFigures:
    """One trial's figures (see the module docstring); times are ns on the protocol's clock."""

    session: str
    track: str
    condition: str
    day: int
    start_ns: int
    finish_ns: int
    finished: bool
    completion_s: float | None
    path_m: float
    clearance_min_m: float | None
    clearance_mean_m: float | None
    safety_stops: int | None
    collisions: int | None
    help_requests: int | None
    fallbacks: int | None
    help_ticks: int | None
    jerk_rms: float | None
    jerk_topic: str | None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def command_role(protocol: Protocol) -> str:
    """The role whose angular command's jerk is measured: ``trials.command``, else the executed joint command,
    else the user's."""
    return protocol.trials.command or ("joint_cmd" if "joint_cmd" in protocol.topics else "user_cmd")


@dataclass(frozen=True)
class _Odom:
    t: I64
    x: F64
    y: F64
    yaw: F64


def _odom(frame: pl.DataFrame) -> _Odom:
    if "yaw" in frame.columns:
        yaw = frame.get_column("yaw").cast(pl.Float64).to_numpy()
    else:
        q = [frame.get_column(c).cast(pl.Float64).to_numpy() for c in ("_qx", "_qy", "_qz", "_qw")]
        yaw = np.asarray(quaternion_yaw(*q), dtype=np.float64)
    return _Odom(
        frame.get_column("t_ns").to_numpy(),
        frame.get_column("x").cast(pl.Float64).to_numpy(),
        frame.get_column("y").cast(pl.Float64).to_numpy(),
        yaw,
    )


def _topic_file(sess: IngestedSession, topic: str) -> Path | None:
    """The Parquet file of ``topic`` in the trial's ingested folder, ``None`` where the log has no messages on it."""
    entry = sess.topics.get(topic)
    return None if entry is None or not entry.get("file") else sess.folder / str(entry["file"])


def _topic_times(sess: IngestedSession, topic: str) -> I64 | None:
    """Log times of ``topic``'s messages, ``None`` where the log has none."""
    path = _topic_file(sess, topic)
    if path is None:
        return None
    return np.sort(read_fields(path, {}, session=sess.name).get_column("log_time_ns").to_numpy())


def _start(marker: Marker, odom: _Odom, sess: IngestedSession, protocol: Protocol) -> int:
    if marker.kind == "topic" and marker.topic is not None:
        times = _topic_times(sess, marker.topic)
        if times is None or times.size == 0:
            raise DataError(
                f"no {marker.topic} message marks the trial's start",
                path=sess.folder,
                fix=f"record {marker.topic}, or set trials: start: first_motion in {protocol.source or 'the protocol'}",
            )
        return int(times[0])
    if marker.kind == "first_motion":
        tr = protocol.trials
        turned = np.abs((odom.yaw - odom.yaw[0] + math.pi) % (2 * math.pi) - math.pi)
        moved = (np.hypot(odom.x - odom.x[0], odom.y - odom.y[0]) > tr.motion_m) | (turned > tr.motion_rad)
        if moved.any():
            return int(odom.t[int(np.argmax(moved))])
    return int(odom.t[0])


def _finish(marker: Marker, odom: _Odom, start_ns: int, sess: IngestedSession) -> tuple[int, bool]:
    """The finish and whether it was reached (else the odometry's last message)."""
    end = int(odom.t[-1])
    if marker.kind == "topic" and marker.topic is not None:
        times = _topic_times(sess, marker.topic)
        after = times[times >= start_ns] if times is not None else times
        return (int(after[0]), True) if after is not None and after.size else (end, False)
    if marker.kind == "region" and marker.region is not None:
        x, y, radius = marker.region
        inside = (odom.t >= start_ns) & (np.hypot(odom.x - x, odom.y - y) <= radius)
        return (int(odom.t[int(np.argmax(inside))]), True) if inside.any() else (end, False)
    return end, True


def _recorded_s(odom: _Odom, finish_ns: int) -> float:
    """How long the trial had been recorded at its finish: from the odometry's first message, plus one
    odometry period (N messages cover N periods), so a recorder stopped at the timeout reads the timeout."""
    period = float(np.median(np.diff(odom.t))) if odom.t.size > 1 else 0.0
    return (finish_ns - int(odom.t[0]) + period) * 1e-9


def _rising_edges(t: I64, value: Bools, start_ns: int, finish_ns: int) -> int:
    """Rising edges of a state sampled at ``t``, within ``[start, finish]`` (the state before the start counts
    as the first previous value)."""
    inside = (t >= start_ns) & (t <= finish_ns)
    before = value[t < start_ns]
    prev = np.concatenate([[bool(before[-1]) if before.size else False], value[inside][:-1]])
    return int(np.sum(value[inside] & ~prev))


def _flag(sess: IngestedSession, flag: Flag | None, start_ns: int, finish_ns: int) -> int | None:
    path = None if flag is None else _topic_file(sess, flag.topic)
    if flag is None or path is None:
        return None
    frame = read_fields(path, {"value": (flag.value,)}, session=sess.name, required=("value",))
    frame = frame.sort("log_time_ns", maintain_order=True)
    value = frame.get_column("value").cast(pl.Float64).fill_null(0.0).to_numpy() != 0.0
    return _rising_edges(frame.get_column("log_time_ns").to_numpy(), value, start_ns, finish_ns)


def _fallbacks(
    sess: IngestedSession, topic: str | None, help_state: tuple[I64, Bools] | None, start_ns: int, finish_ns: int
) -> tuple[int | None, int | None]:
    path = None if topic is None else _topic_file(sess, topic)
    if path is None:
        return None, None
    frame = pl.read_parquet(path, columns=["log_time_ns", "data"])
    frame = frame.filter(pl.col("log_time_ns").is_between(start_ns, finish_ns)).sort("log_time_ns")
    t = frame.get_column("log_time_ns").to_numpy()
    data = frame.get_column("data")
    fell = (data.str.len_chars() > 0) if data.dtype == pl.String else (data.cast(pl.Float64) != 0.0)
    fell_np = fell.fill_null(False).to_numpy().astype(bool)
    held = np.ones(t.size, dtype=bool)
    if help_state is not None:
        idx, _ = latest_at_or_before(help_state[0], t, np.iinfo(np.int64).max)
        held = (idx >= 0) & help_state[1][np.maximum(idx, 0)]
    return int(np.sum(fell_np & held)), int(np.sum(held))


def _ticks(start_ns: int, finish_ns: int, period_ns: int) -> I64:
    return np.arange(start_ns, finish_ns + 1, period_ns, dtype=np.int64)


def _jerk_rms(t: I64, ang: F64, ticks: I64, max_age_ns: int, period_ns: int) -> float | None:
    idx, _ = latest_at_or_before(t, ticks, max_age_ns)
    w = np.where(idx >= 0, ang[np.maximum(idx, 0)], np.nan)
    jerk = np.diff(w, 2) / (period_ns * 1e-9) ** 2
    jerk = jerk[np.isfinite(jerk)]
    return float(np.sqrt(np.mean(jerk**2))) if jerk.size else None


def _loaded(sess: IngestedSession, protocol: Protocol) -> Any:
    """The trial's streams as sync loads them: the roles :data:`_ROLES` the log records (odometry required)."""
    from ladpipe.sync.session import load_session

    if protocol.topics.get("odom") is None:
        raise DataError(
            "the protocol names no odometry: trials cannot be measured",
            path=protocol.source or None,
            fix="add topics: odom: <nav_msgs/Odometry topic>",
        )
    have = set(sess.topics)
    topics: dict[str, Any] = {}
    for role in _ROLES:
        value = protocol.topics.get(role)
        if value is None:
            continue
        wanted = value if isinstance(value, list) else [value]
        if role in ("odom", "tf_static") or all(t in have for t in wanted):
            topics[role] = value
    return load_session(sess, dataclasses.replace(protocol, topics=topics))


def measure_trial(session: Session, protocol: Protocol) -> TrialFigures:
    """The figures of one trial (``session`` with a ``condition``) from its log, as ``protocol`` says."""
    from ladpipe.ingest.messages import LogMessages

    tr = protocol.trials
    wanted = [*protocol.scan_topics, *TF_TOPICS]
    wanted += [str(protocol.topics[r]) for r in _ROLES if r not in ("scans", "tf_static") and r in protocol.topics]
    wanted += [str(protocol.topics["tf_static"])] if "tf_static" in protocol.topics else []
    wanted += [m.topic for m in (tr.start, tr.finish) if m.topic is not None]
    wanted += [f.topic for f in (tr.safety_stop, tr.collision) if f is not None]
    wanted += [tr.fallback] if tr.fallback is not None else []
    with LogMessages(session.log, wanted) as log:
        try:
            return _figures(session, protocol, IngestedSession.read(log.folder))
        except LadpipeError as err:
            if err.path is None or not Path(err.path).is_relative_to(log.folder):
                raise
            # the temporary folder is gone when the user reads the message: name the log instead
            raise DataError(f"trial {session.id!r}: {err.what}", path=session.log, fix=err.fix) from err


def _clearance(loaded: Any, ticks: I64) -> tuple[float | None, float | None]:
    """The minimum and mean over ``ticks`` of the merged scan's nearest return."""
    from ladpipe.sync.session import merged_scans

    _, present, min_range, _ = merged_scans(loaded, ticks)
    near = min_range[present & np.isfinite(min_range)].astype(np.float64)
    return (float(near.min()), float(near.mean())) if near.size else (None, None)


def _figures(session: Session, protocol: Protocol, sess: IngestedSession) -> TrialFigures:
    """The figures of ``session`` from its log ingested into ``sess``."""
    tr = protocol.trials
    role = command_role(protocol)
    loaded = _loaded(sess, protocol)
    streams = {s.role: s for s in loaded.streams}
    odom = _odom(streams["odom"].frame)
    start_ns = _start(tr.start, odom, sess, protocol)
    finish_ns, finished = _finish(tr.finish, odom, start_ns, sess)
    completion = (finish_ns - start_ns) * 1e-9
    if tr.timeout_s is not None and _recorded_s(odom, finish_ns) >= tr.timeout_s:
        finished = False
    inside = (odom.t >= start_ns) & (odom.t <= finish_ns)
    path_m = float(np.sum(np.hypot(np.diff(odom.x[inside]), np.diff(odom.y[inside]))))
    ticks = _ticks(start_ns, finish_ns, protocol.period_ns)
    clear_min, clear_mean = _clearance(loaded, ticks) if "scans" in streams else (None, None)
    help_state = None
    if "help" in streams:
        h = streams["help"]
        help_state = (h.times, h.frame.get_column("help").cast(pl.Float64).fill_null(0.0).to_numpy() != 0.0)
    fallbacks, help_ticks = _fallbacks(sess, tr.fallback, help_state, start_ns, finish_ns)
    jerk = None
    if role in streams:
        c = streams[role]
        ang = c.frame.get_column(f"{role.split('_')[0]}_ang").cast(pl.Float64).to_numpy()
        jerk = _jerk_rms(c.times, ang, ticks, c.plan.max_age_ns, protocol.period_ns)
    return TrialFigures(
        session=session.id,
        track=str(session.track if session.track is not None else session.course),
        condition=str(session.condition),
        day=session.day,
        start_ns=start_ns,
        finish_ns=finish_ns,
        finished=finished,
        completion_s=completion if finished else None,
        path_m=path_m,
        clearance_min_m=clear_min,
        clearance_mean_m=clear_mean,
        safety_stops=_flag(sess, tr.safety_stop, start_ns, finish_ns),
        collisions=_flag(sess, tr.collision, start_ns, finish_ns),
        help_requests=None if help_state is None else _rising_edges(*help_state, start_ns, finish_ns),
        fallbacks=fallbacks,
        help_ticks=help_ticks,
        jerk_rms=jerk,
        jerk_topic=str(protocol.topics[role]) if role in streams else None,
    )

