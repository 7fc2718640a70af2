"""One session onto the grid: read its streams, pick a clock, resample, merge the chosen scans, diagnose."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from ladpipe.errors import DataError, FormatError
from ladpipe.protocol import Protocol
from ladpipe.runtime.features import ScannerGeometry, invert, merge_scans
from ladpipe.runtime.frames import TF_TOPICS, frame_id, quaternion_yaw
from ladpipe.sessions import no_demonstrator
from ladpipe.sync.clock import REMOTE_THRESHOLD_NS, ClockFit, fit_clock
from ladpipe.sync.diagnostics import topic_quality
from ladpipe.sync.ingested import IngestedSession, read_fields
from ladpipe.sync.resample import Resampling, live_window, make_grid, nearest, resample_all
from ladpipe.sync.schema import AGE_ROLES, KEY_COLUMNS, STREAM_COLUMNS, synced_schema
from ladpipe.sync.streams import ROLE_FIELDS, SCAN_FIELDS
from ladpipe.sync.tf import mount_poses, read_transforms

__all__ = ["SyncResult", "demonstrator_roles", "sync_session"]

DEFAULT_TOLERANCE_MS = 100.0
DEFAULT_STATE_TOLERANCE_MS = 1000.0
#: Scans merged per batch (bounds memory on long sessions).
MERGE_BATCH = 4096


@dataclass(frozen=True)
class SyncResult:
    """A session on the grid and its diagnostics."""

    table: pa.Table
    diagnostics: dict[str, Any]


@dataclass
class _Stream:
    role: str
    topic: str
    path: Path
    frame: pl.DataFrame  # t_ns (chosen clock) + value columns (+ _idx for scans)
    quality: dict[str, Any]
    clock: dict[str, Any]
    #: Times proven strictly increasing by the quality pass (log clock, none out of order, no duplicates).
    strict: bool = False


def _tolerance_ns(protocol: Protocol, role: str) -> int:
    default = DEFAULT_STATE_TOLERANCE_MS if role in protocol.states else DEFAULT_TOLERANCE_MS
    return round(protocol.tolerance_ms.get(role, default) * 1e6)


def _remote_roles(protocol: Protocol) -> tuple[str, ...] | None:
    value = protocol.raw.get("remote_clock")
    if value is None:
        return None
    return tuple([value] if isinstance(value, str) else value)


def _timed(
    raw: pl.DataFrame,
    role: str,
    protocol: Protocol,
    remote: tuple[str, ...] | None,
) -> tuple[pl.DataFrame, dict[str, Any]]:
    """Add ``t_ns`` on the protocol's clock; report the stamp clock fit (and correction, if remote)."""
    log = raw.get_column("log_time_ns").to_numpy()
    stamp_col = raw.get_column("stamp_ns")
    has_stamp = stamp_col.null_count() < raw.height
    stamp = stamp_col.fill_null(0).to_numpy() if has_stamp else None
    fit: ClockFit | None = fit_clock(stamp, log) if stamp is not None else None
    is_remote = fit is not None and (
        role in remote if remote is not None else abs(fit.median_delay_ns) > REMOTE_THRESHOLD_NS
    )
    info: dict[str, Any] = {
        "stamped": has_stamp,
        "remote": is_remote,
        "fit": None if fit is None else fit.to_dict(),
    }
    if protocol.clock == "header_stamp" and stamp is not None:
        t = fit.correct(stamp, log) if (is_remote and fit is not None) else stamp
        t = np.where(stamp > 0, t, log)
        info["used"] = "header_stamp (corrected to the log clock)" if is_remote else "header_stamp"
    else:
        t = log
        info["used"] = "log_time"
    return raw.with_columns(pl.Series("t_ns", t, dtype=pl.Int64)), info


def demonstrator_roles(protocol: Protocol) -> tuple[str, ...]:
    """Roles the demonstrator publishes (protocol key ``demonstrator_roles``; default ``assist_cmd``)."""
    value = protocol.raw.get("demonstrator_roles", ["assist_cmd"])
    return tuple([value] if isinstance(value, str) else value)


def _absent_demonstrator(sess: IngestedSession, protocol: Protocol, role: str, topic: str) -> bool:
    """A demonstrator stream may be missing, only in a session recorded without one."""
    return (
        role in demonstrator_roles(protocol)
        and no_demonstrator(sess.keys)
        and topic not in sess.topics
        and not sess.has_file(topic)
    )


def _load(
    sess: IngestedSession, protocol: Protocol
) -> tuple[list[_Stream], dict[str, ScannerGeometry], dict[str, str]]:
    """The session's streams, and each scanner's geometry (mount from /tf_static) and frame id."""
    remote = _remote_roles(protocol)
    streams: list[_Stream] = []
    geometry: dict[str, ScannerGeometry] = {}
    frames: dict[str, str] = {}
    for role in protocol.stream_roles():
        topics = protocol.scan_topics if role == "scans" else (protocol.topic(role),)
        for topic in topics:
            if _absent_demonstrator(sess, protocol, role, topic):
                continue
            path = sess.topic_file(topic, protocol)
            spec = SCAN_FIELDS if role == "scans" else ROLE_FIELDS[role]
            raw = read_fields(path, spec.columns, session=sess.name, required=spec.required)
            if raw.height == 0:
                raise DataError(
                    f"session {sess.name!r}: topic {topic} has no messages",
                    path=path,
                    fix="drop the empty session from sessions.yaml or re-record it",
                )
            quality = topic_quality(
                raw.get_column("log_time_ns").to_numpy(),
                raw.get_column("stamp_ns").fill_null(0).to_numpy()
                if raw.get_column("stamp_ns").null_count() < raw.height
                else None,
            )
            frame, clock = _timed(raw, role, protocol, remote)
            if role == "scans":
                _check_constant_geometry(frame, path, sess.name, topic)
                geometry[topic], frames[topic] = _scan_geometry(frame, path, sess.name)
                frame = frame.select("t_ns", pl.int_range(0, pl.len(), dtype=pl.Int64).alias("_idx"))
            else:
                frame = frame.select("t_ns", *spec.columns)
            strict = clock["used"] == "log_time" and not quality["out_of_order_log"] and not quality["duplicates"]
            streams.append(_Stream(role, topic, path, frame, quality, clock, strict))
    if frames:
        static = protocol.topic("tf_static")
        recorded = [t for t in dict.fromkeys((static, *TF_TOPICS)) if t in sess.topics] or [static]
        tf_paths = [sess.topic_file(t, protocol) for t in recorded]  # none recorded: one line naming static
        poses = mount_poses(
            read_transforms(tf_paths),
            list(frames.values()),
            protocol.base_frame,
            path=tf_paths[0],
            session=sess.name,
        )
        for topic, g in geometry.items():
            p = poses[frames[topic]]
            geometry[topic] = ScannerGeometry(
                g.angle_min, g.angle_increment, g.n_beams, g.range_min, g.range_max, p.x, p.y, p.yaw
            )
    return streams, geometry, frames


#: LaserScan fields the merge assumes fixed per scanner (the beam count is checked on the scans used).
GEOMETRY_FIELDS = ("frame_id", "angle_min", "angle_increment", "range_min", "range_max")


def _check_constant_geometry(frame: pl.DataFrame, path: Path, session: str, topic: str) -> None:
    """A clear error where a scanner's geometry changes mid-session (one vectorised pass per field)."""
    for name in GEOMETRY_FIELDS:
        col = frame.get_column(name)
        first = col[0]
        changed = col.is_null() if first is None else (col != first).fill_null(True)
        if changed.any():
            k = int(changed.arg_true()[0])
            raise DataError(
                f"session {session!r}: {topic} changes its scan geometry mid-session ({name} {first!r} -> "
                f"{col[k]!r} at message {k}, log time {frame.get_column('log_time_ns')[k]} ns)",
                path=path,
                fix="the scan merge needs one geometry per scanner: split the session where the scanner was "
                "reconfigured, or re-record it",
            )


def _scan_geometry(frame: pl.DataFrame, path: Path, session: str) -> tuple[ScannerGeometry, str]:
    row = frame.row(0, named=True)
    name = frame_id(str(row.get("frame_id") or ""))
    if not name:
        raise DataError(
            f"session {session!r}: scans carry no header.frame_id",
            path=path,
            fix="the scanner's frame must be named so its mount can be found in /tf_static",
        )
    first = pq.read_table(path, columns=["ranges"]).slice(0, 1).column(0).to_pylist()[0] or []
    return ScannerGeometry(
        float(row["angle_min"]),
        float(row["angle_increment"]),
        len(first),
        float(row["range_min"]),
        float(row["range_max"]),
        0.0,
        0.0,
        0.0,
    ), name


def _gather_ranges(path: Path, idx: npt.NDArray[np.int64], n_beams: int) -> npt.NDArray[np.float32]:
    """Only the chosen rows of a scanner's ``ranges`` column, as an ``(len(idx), n_beams)`` array."""
    col = pq.read_table(path, columns=["ranges"]).column(0).combine_chunks()
    chosen = col.take(pa.array(idx, pa.int64()))
    fixed = pa.types.is_fixed_size_list(chosen.type)
    lengths = None if fixed else chosen.value_lengths().to_numpy(zero_copy_only=False)
    if (
        chosen.null_count
        or (fixed and chosen.type.list_size != n_beams)
        or (lengths is not None and np.any(lengths != n_beams))
    ):
        raise FormatError(
            f"scans change width (expected {n_beams} readings each)",
            path=path,
            fix="one LaserScan topic must keep its beam count",
        )
    values = chosen.flatten().to_numpy(zero_copy_only=False)
    return np.asarray(values, dtype=np.float32).reshape(idx.size, n_beams)


def _merged_scans(
    grid: pl.DataFrame, scans: list[_Stream], geometry: dict[str, ScannerGeometry], protocol: Protocol
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_], npt.NDArray[np.float32], pa.Array]:
    """Resample each scanner by index, then merge and invert only the chosen scans."""
    tol = _tolerance_ns(protocol, "scans")
    idx_cols, ages = [], []
    for k, s in enumerate(scans):
        j = nearest(grid, s.frame, f"s{k}", tol, strictly_increasing=s.strict)
        idx_cols.append(j.get_column("_idx"))
        ages.append(j.get_column(f"age_s{k}_ns"))
    present = np.ones(grid.height, dtype=bool)
    for c in idx_cols:
        present &= c.is_not_null().to_numpy()
    rows = np.flatnonzero(present)
    beams = protocol.scan_beams
    inverted = np.zeros((grid.height, beams), dtype=np.float32)
    min_range = np.full(grid.height, np.nan, dtype=np.float32)
    gathered = [
        _gather_ranges(s.path, idx_cols[k].to_numpy()[rows].astype(np.int64), geometry[s.topic].n_beams)
        for k, s in enumerate(scans)
    ]
    for lo in range(0, rows.size, MERGE_BATCH):
        sel = rows[lo : lo + MERGE_BATCH]
        merged = merge_scans([g[lo : lo + MERGE_BATCH] for g in gathered], [geometry[s.topic] for s in scans], beams)
        merged = np.atleast_2d(merged)
        inverted[sel] = invert(merged)
        min_range[sel] = merged.min(axis=1)
    stacked = np.stack([a.fill_null(0).to_numpy() for a in ages]).astype(np.int64)
    worst = stacked[np.argmax(np.abs(stacked), axis=0), np.arange(grid.height)]
    age = pa.array(worst, pa.int64(), mask=~present)
    return inverted, present, min_range, age


def _fixed_list(values: npt.NDArray[np.float32], valid: npt.NDArray[np.bool_]) -> pa.Array:
    beams = values.shape[1]
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1), pa.float32()), beams, mask=pa.array(~valid))


def _key_value(sess: IngestedSession, name: str) -> Any:
    if name == "session":
        return sess.name
    return sess.keys.get(name)


def sync_session(sess: IngestedSession, protocol: Protocol) -> SyncResult:
    """Resample one ingested session onto the protocol's grid (pure apart from reading its files)."""
    streams, geometry, frames = _load(sess, protocol)
    window = live_window([s.frame for s in streams])
    if window is None:
        raise DataError(
            f"session {sess.name!r}: its streams never overlap in time, so the grid is empty",
            path=sess.folder,
            fix="check the log covers every protocol topic at once",
        )
    grid = make_grid(window[0], window[1], protocol.period_ns)
    if grid.height == 0:
        raise DataError(
            f"session {sess.name!r}: the streams overlap for less than one grid period",
            path=sess.folder,
            fix="record a longer session",
        )
    n = grid.height
    columns: dict[str, Any] = {"t_ns": grid.get_column("t_ns").to_numpy()}
    types = {f.name: f.type for f in synced_schema(protocol.scan_beams)}
    for name, _ in KEY_COLUMNS:
        value = _key_value(sess, name)
        columns[name] = pa.array([value] * n, types[name]) if value is not None else pa.nulls(n, types[name])
    scans = [s for s in streams if s.role == "scans"]
    inverted, present, min_range, scan_age = _merged_scans(grid, scans, geometry, protocol)
    columns["scan"] = _fixed_list(inverted, present)
    columns["min_range"] = pa.array(
        np.where(present, min_range, np.nan), pa.float32(), mask=~present | ~np.isfinite(min_range)
    )
    joined = resample_all(
        grid,
        [
            Resampling(
                s.role,
                s.frame,
                _tolerance_ns(protocol, s.role),
                state=s.role in protocol.states,
                strictly_increasing=s.strict,
            )
            for s in streams
            if s.role != "scans"
        ],
    )
    coverage: dict[str, float] = {"scans": float(present.mean())}
    for s in streams:
        if s.role != "scans":
            coverage[s.role] = float(np.mean(joined.get_column(f"age_{s.role}_ns").is_not_null().to_numpy()))
    if "odom" in protocol.topics:
        q = [joined.get_column(c).cast(pl.Float64).to_numpy() for c in ("_qx", "_qy", "_qz", "_qw")]
        joined = joined.with_columns(pl.Series("yaw", quaternion_yaw(*q)).fill_nan(None))
    for name in STREAM_COLUMNS:
        columns[name] = (
            pa.array(joined.get_column(name).cast(_pl_type(types[name])).to_arrow(), types[name])
            if name in joined.columns
            else pa.nulls(n, types[name])
        )
    columns["gaze_ok"] = _gaze_ok(joined, protocol, n)
    for role in AGE_ROLES:
        if role == "scans":
            columns["age_scans_ns"] = scan_age
        elif f"age_{role}_ns" in joined.columns:
            columns[f"age_{role}_ns"] = joined.get_column(f"age_{role}_ns").to_arrow()
        else:
            columns[f"age_{role}_ns"] = pa.nulls(n, pa.int64())
    table = pa.Table.from_pydict(columns, schema=synced_schema(protocol.scan_beams))
    return SyncResult(
        table,
        _diagnostics(
            sess,
            protocol,
            streams,
            window=window,
            table=table,
            coverage=coverage,
            scanners=[
                {"topic": t, "frame_id": frames[t], **asdict(geometry[t])}
                for t in protocol.scan_topics
                if t in geometry
            ],
        ),
    )


def _pl_type(t: pa.DataType) -> type[pl.DataType]:
    return pl.Boolean if t == pa.bool_() else pl.Float64


def _gaze_ok(joined: pl.DataFrame, protocol: Protocol, n: int) -> pa.Array:
    """Gaze usable at a tick: present, valid, finite, fresh enough, confident enough (where reported)."""
    if "gaze_yaw" not in joined.columns:
        return pa.nulls(n, pa.bool_())
    max_age = round(protocol.gaze_max_age_ms * 1e6)
    ok = (
        pl.col("age_gaze_ns").is_not_null()
        & pl.col("gaze_yaw").is_not_null()
        & pl.col("gaze_yaw").is_finite()
        & pl.col("gaze_valid").fill_null(True)
        & (pl.col("age_gaze_ns").abs() <= max_age)
        & (pl.col("gaze_confidence").fill_null(math.inf).fill_nan(-math.inf) >= protocol.gaze_min_confidence)
    )
    return joined.select(ok.fill_null(False)).to_series().to_arrow()


def _diagnostics(
    sess: IngestedSession,
    protocol: Protocol,
    streams: list[_Stream],
    *,
    window: tuple[int, int],
    table: pa.Table,
    coverage: dict[str, float],
    scanners: list[dict[str, Any]],
) -> dict[str, Any]:
    gaze_ok = table.column("gaze_ok").to_numpy(zero_copy_only=False)
    help_col = table.column("help")
    n = table.num_rows
    topics = {s.topic: {"role": s.role, **s.quality, "clock": s.clock} for s in streams}
    return {
        "session": sess.name,
        "keys": dict(sess.keys),
        "protocol": protocol.name,
        "clock": protocol.clock,
        "rate_hz": protocol.rate_hz,
        "grid": {
            "start_ns": int(table.column("t_ns")[0].as_py()),
            "end_ns": int(table.column("t_ns")[-1].as_py()),
            "ticks": n,
            "live_start_ns": window[0],
            "live_end_ns": window[1],
        },
        "coverage": {k: round(v, 6) for k, v in coverage.items()},
        "scanners": scanners,  # layout + mount of each scanner, in protocol order: what the chair must merge alike
        "topics": topics,
        "absent": sorted(
            {*protocol.scan_topics, *(protocol.topic(r) for r in protocol.stream_roles() if r != "scans")}
            - {s.topic for s in streams}
        ),
        "clock_offsets": {s.topic: s.clock["fit"] for s in streams if s.clock["remote"]},
        "gaze_failure_share": None
        if table.column("gaze_ok").null_count == n
        else round(float(1.0 - np.mean(gaze_ok.astype(bool))), 6),
        "help_share": None
        if help_col.null_count == n
        else round(float(np.mean(help_col.fill_null(False).to_numpy(zero_copy_only=False))), 6),
    }
