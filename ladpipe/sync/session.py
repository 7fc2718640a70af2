"""One session onto the grid: read its streams, pick a clock, sample them causally, merge the chosen scans.

The protocol is compiled once into its sampling plan (``ladpipe.sync.plan``). At each tick the target streams
(the demonstrator's command) and the help state are taken at the tick; every other stream as of the target's
own sample time minus the demonstrator's reaction delay (the tick minus the delay where the tick has no target
sample): the latest message at or before that time, at most its maximum age old
(``ladpipe.runtime.sampling``, the rule the chair applies live). Loading is separate from sampling so that the
stage can estimate the delay over every session first (``ladpipe.sync.delay_inputs`` takes what the estimate in
``ladpipe.sync.alignment`` needs from a loaded session).
"""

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
from ladpipe.ingest.keys import items_per_row
from ladpipe.protocol import Protocol
from ladpipe.runtime.features import (
    MAX_SCANNER_BEAMS,
    ScannerGeometry,
    has_reading,
    invert,
    merge_scans,
)
from ladpipe.runtime.fields import split_candidates
from ladpipe.runtime.frames import TF_TOPICS, Pose2D, frame_id, quaternion_yaw
from ladpipe.runtime.sampling import DELAYED, SamplingPlan, StreamPlan, latest_at_or_before
from ladpipe.sessions import no_demonstrator
from ladpipe.sync.alignment import DelayPath
from ladpipe.sync.clock import REMOTE_THRESHOLD_NS, ClockFit, fit_clock, fit_problems, recording_span, stamp_jumps
from ladpipe.sync.diagnostics import topic_quality
from ladpipe.sync.grid import make_grid
from ladpipe.sync.ingested import IngestedSession, read_fields
from ladpipe.sync.plan import compile_plan, gaze_codes
from ladpipe.sync.schema import AGE_ROLES, KEY_COLUMNS, STREAM_COLUMNS, synced_schema
from ladpipe.sync.streams import ROLE_FIELDS, SCAN_FIELDS
from ladpipe.sync.tf import mount_poses, read_transforms

__all__ = [
    "LoadedSession",
    "SyncResult",
    "load_session",
    "merged_scans",
    "sample_session",
]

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
    plan: StreamPlan
    frame: pl.DataFrame  # t_ns (chosen clock, non-decreasing) + value columns (+ _idx: file row, for scans)
    quality: dict[str, Any]
    clock: dict[str, Any]

    @property
    def times(self) -> npt.NDArray[np.int64]:
        return self.frame.get_column("t_ns").to_numpy()


@dataclass
class LoadedSession:
    """A session's streams on one clock, sorted, with its scanners' geometry: ready to sample."""

    sess: IngestedSession
    protocol: Protocol
    plan: SamplingPlan
    streams: list[_Stream]
    geometry: dict[str, ScannerGeometry]
    frames: dict[str, str]

    def target_stream(self) -> _Stream | None:
        """The first demonstrator stream present (its sample times anchor the delayed features)."""
        roles = self.protocol.demonstrator_roles
        return next((s for r in roles for s in self.streams if s.role == r), None)


def _timed(
    raw: pl.DataFrame,
    role: str,
    protocol: Protocol,
    remote: tuple[str, ...] | None,
    span: tuple[int, int],
) -> tuple[pl.DataFrame, dict[str, Any]]:
    """Add ``t_ns`` on the protocol's clock and ``_clock_ok`` (False for the rows a clock fault spoils); report
    the stamp clock fit (and correction, if remote) and the faults.

    Faults: log times outside the recording's ``span`` (:func:`ladpipe.sync.clock.recording_span`); stamps that
    jump off their clock line, and a clock line past the limits, on the streams whose stamps say something
    about the clock used (every stamped stream on ``header_stamp``; on ``log_time`` the ones stamped on the
    recorder's own clock, where a jump means the log clock went back or forth).
    """
    log = raw.get_column("log_time_ns").to_numpy()
    stamp_col = raw.get_column("stamp_ns")
    has_stamp = stamp_col.null_count() < raw.height
    stamp = stamp_col.fill_null(0).to_numpy() if has_stamp else None
    apart = (log < span[0]) | (log > span[1])
    jumps = stamp_jumps(stamp, log) & ~apart if stamp is not None else np.zeros(log.size, bool)
    shown = stamp if stamp is not None else log
    clean = ~(apart | jumps)
    fit: ClockFit | None = fit_clock(stamp[clean], log[clean]) if stamp is not None else None
    is_remote = fit is not None and (
        role in remote if remote is not None else abs(fit.median_delay_ns) > REMOTE_THRESHOLD_NS
    )
    checked = fit is not None and (protocol.clock == "header_stamp" or not is_remote)
    faults = []
    if apart.any():
        faults.append(f"{int(apart.sum())} log time(s) apart from the recording (e.g. {int(log[apart][0])} ns, the "
                      f"recording spans {span[0]}-{span[1]} ns)")
    if checked and jumps.any():
        k = int(np.argmax(jumps))
        faults.append(f"{int(jumps.sum())} header stamp(s) jump off the log clock (e.g. {int(shown[k])} ns at "
                      f"log time {int(log[k])} ns)")
    elif not checked:
        jumps[:] = False
    windows: list[list[int]] = []  # log-time windows every stream's messages are doubtful in (on log_time)
    if checked and jumps.any() and protocol.clock == "log_time":  # the log clock went back or forth
        windows.append([int(log[jumps].min()), int(log[jumps].max())])
    if checked and fit is not None and (problems := fit_problems(fit)):
        faults.append(f"its header stamps fit the log clock with {' and '.join(problems)}")
    keep = ~(apart | jumps)
    info: dict[str, Any] = {
        "stamped": has_stamp,
        "remote": is_remote,
        "fit": None if fit is None else fit.to_dict(),
        "faults": faults,
        "dropped": int(np.count_nonzero(~keep)),
        "log_windows": windows,
    }
    if protocol.clock == "header_stamp" and stamp is not None:
        t = fit.correct(stamp, log) if (is_remote and fit is not None) else stamp
        t = np.where(stamp > 0, t, log)
        info["used"] = "header_stamp (corrected to the log clock)" if is_remote else "header_stamp"
    else:
        t = log
        info["used"] = "log_time"
    return raw.with_columns(pl.Series("t_ns", t, dtype=pl.Int64), pl.Series("_clock_ok", keep)), info


def _absent_demonstrator(sess: IngestedSession, protocol: Protocol, role: str, topic: str) -> bool:
    """A demonstrator stream may be missing, only in a session recorded without one."""
    return (
        role in protocol.demonstrator_roles
        and no_demonstrator(sess.keys)
        and topic not in sess.topics
        and not sess.has_file(topic)
    )


def load_session(sess: IngestedSession, protocol: Protocol, *, allow_clock_faults: bool = False) -> LoadedSession:
    """The session's streams (sorted on the protocol's clock), each scanner's geometry (mount from
    /tf_static) and frame id.

    A clock fault (see :func:`_timed`) fails the session with one error naming every faulty topic; with
    ``allow_clock_faults`` the messages it spoils are dropped instead (counted in the diagnostics)."""
    plan = compile_plan(protocol)
    faults: list[str] = []
    remote = protocol.remote_clock
    streams: list[_Stream] = []
    geometry: dict[str, ScannerGeometry] = {}
    frames: dict[str, str] = {}
    read: list[tuple[StreamPlan, str, Path, dict[str, tuple[str, ...]], pl.DataFrame]] = []
    for sp in plan.streams:
        role = sp.role
        for topic in sp.topics:
            if _absent_demonstrator(sess, protocol, role, topic):
                continue
            path = sess.topic_file(topic, protocol)
            fields = {c: split_candidates(p) for c, p in sp.columns.items()}
            base = SCAN_FIELDS.required if role == "scans" else ROLE_FIELDS[role].required
            mapped = protocol.mappings.get(role, {})
            required = tuple(c for c in fields if c in base or c in mapped)
            raw = read_fields(path, fields, session=sess.name, required=required, role=role, protocol=protocol)
            if raw.height == 0:
                raise DataError(
                    f"session {sess.name!r}: topic {topic} has no messages",
                    path=path,
                    fix="drop the empty session from sessions.yaml or re-record it",
                )
            read.append((sp, topic, path, fields, raw))
    span = recording_span([raw.get_column("log_time_ns").to_numpy() for *_, raw in read])
    for sp, topic, path, fields, raw in read:
        role = sp.role
        quality = topic_quality(
            raw.get_column("log_time_ns").to_numpy(),
            raw.get_column("stamp_ns").fill_null(0).to_numpy()
            if raw.get_column("stamp_ns").null_count() < raw.height
            else None,
        )
        frame, clock = _timed(raw, role, protocol, remote, span)
        steps = (sess.topics.get(topic) or {}).get("log_clock_back") or []
        if steps and protocol.clock == "log_time":  # seen by ingest, in the order the recorder wrote
            worst = max(before - after for before, after in steps)
            clock["faults"].append(f"the recorder's log clock went back {len(steps)} time(s) (by up to "
                                   f"{worst / 1e9:.3g} s)")
            clock["log_windows"].extend([int(after), int(before)] for before, after in steps)
        faults.extend(f"{topic}: {f}" for f in clock["faults"])
        if role == "scans":  # _idx: the row in the topic's file, where its ranges are read
            frame = frame.with_columns(pl.int_range(0, pl.len(), dtype=pl.Int64).alias("_idx"))
            frame = frame.filter(pl.col("_clock_ok")) if clock["dropped"] else frame
            _check_constant_geometry(frame, path, sess.name, topic)
            geometry[topic], frames[topic] = _scan_geometry(frame, path, sess.name)
            frame = frame.select("t_ns", "_idx")
        else:
            frame = frame.filter(pl.col("_clock_ok")).select("t_ns", *fields)
        streams.append(_Stream(role, topic, path, sp, _sorted(frame), quality, clock))
    windows = [w for s in streams for w in s.clock["log_windows"]]
    for s in streams if windows and allow_clock_faults else []:
        t = pl.col("t_ns")
        inside = pl.any_horizontal([(t >= lo) & (t <= hi) for lo, hi in windows])
        kept = s.frame.filter(~inside)
        s.clock["dropped"] += s.frame.height - kept.height
        s.frame = kept
    if faults and not allow_clock_faults:
        raise DataError(
            f"session {sess.name!r}: clock fault: {'; '.join(faults)}",
            path=sess.folder,
            fix="check the recording's clocks; `ladpipe sync --allow-clock-faults` drops the messages they spoil "
            "and keeps the rest (counted in <session>.sync.json)",
        )
    from_tf = {t: f for t, f in frames.items() if t not in protocol.scan_mounts}
    poses = {t: Pose2D(*protocol.scan_mounts[t]) for t in frames if t in protocol.scan_mounts}
    if from_tf:
        tf_topic = protocol.topics.get("tf_static")
        recorded = [t for t in dict.fromkeys((tf_topic or TF_TOPICS[0], *TF_TOPICS)) if t in sess.topics]
        if not recorded and not (tf_topic and sess.has_file(tf_topic)):
            raise DataError(
                f"session {sess.name!r}: no mount for scanner(s) {', '.join(sorted(from_tf))}: the log has no "
                f"{tf_topic or '/tf_static'} and the protocol gives no scan.mounts",
                path=sess.folder,
                fix="record /tf_static with the scanner mounts, or add scan: mounts: {<topic>: {x: m, y: m, "
                f"yaw: rad}} to {protocol.source or 'the protocol'}",
            )
        tf_paths = [sess.topic_file(t, protocol) for t in recorded or [str(tf_topic)]]
        by_frame = mount_poses(
            read_transforms(tf_paths),
            list(from_tf.values()),
            protocol.base_frame,
            path=tf_paths[0],
            session=sess.name,
        )
        poses.update({t: by_frame[f] for t, f in from_tf.items()})
    for topic, g in geometry.items():
        p = poses[topic]
        geometry[topic] = ScannerGeometry(
            g.angle_min, g.angle_increment, g.n_beams, g.range_min, g.range_max, p.x, p.y, p.yaw
        )
    return LoadedSession(sess, protocol, plan, streams, geometry, frames)


def _sorted(frame: pl.DataFrame) -> pl.DataFrame:
    """``frame`` without null times, in non-decreasing time order (a stable sort: equal times keep the
    recorder's order, so the last one received wins as on the chair)."""
    t = frame.get_column("t_ns")
    if t.null_count():
        frame = frame.filter(pl.col("t_ns").is_not_null())
    if not frame.get_column("t_ns").is_sorted():
        frame = frame.sort("t_ns", maintain_order=True)
    return frame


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
    numbers = {k: float(row[k]) for k in ("angle_min", "angle_increment", "range_min", "range_max")}
    odd = [f"{k} {v}" for k, v in numbers.items() if not math.isfinite(v)]
    if odd:
        raise DataError(
            f"session {session!r}: scans give {', '.join(odd)}, not a finite number",
            path=path,
            fix="the scanner's driver must fill in its geometry: fix its configuration or re-record the session",
        )
    beams = items_per_row(path, "ranges")
    if beams > MAX_SCANNER_BEAMS:
        raise DataError(
            f"session {session!r}: scans have about {beams:.0f} beams, more than the {MAX_SCANNER_BEAMS} a "
            "scanner gives",
            path=path,
            fix="check the scanner's driver configuration, or re-record the session",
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


def merged_scans(
    loaded: LoadedSession, query: npt.NDArray[np.int64], unusable: dict[str, int] | None = None
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_], npt.NDArray[np.float32], pa.Array]:
    """Each scanner's latest scan at or before each query time, merged and inverted (only the chosen ones);
    ``unusable`` (if given) receives, per scanner, the query times whose scan held no real reading."""
    scans = [s for s in loaded.streams if s.role == "scans"]
    n = query.size
    present = np.ones(n, dtype=bool)
    chosen, ages = [], []
    for s in scans:
        idx, age = latest_at_or_before(s.times, query, s.plan.max_age_ns)
        present &= idx >= 0
        chosen.append(idx)
        ages.append(age)
    rows = np.flatnonzero(present)
    beams = loaded.protocol.scan_beams
    inverted = np.zeros((n, beams), dtype=np.float32)
    min_range = np.full(n, np.nan, dtype=np.float32)
    gathered = [
        _gather_ranges(
            s.path,
            s.frame.get_column("_idx").to_numpy()[chosen[k][rows]].astype(np.int64),
            loaded.geometry[s.topic].n_beams,
        )
        for k, s in enumerate(scans)
    ]
    geometry = [loaded.geometry[s.topic] for s in scans]
    # the one scanner rule (ladpipe.runtime.features.has_reading): a scan with no real reading, or any scan of
    # an impossible geometry, is missing, as the chair falls back on it
    usable = np.ones(rows.size, dtype=bool)
    for k, s in enumerate(scans):
        ok = has_reading(gathered[k], geometry[k])
        if unusable is not None:
            unusable[s.topic] = int(np.count_nonzero(~ok))
        usable &= ok
    present[rows[~usable]] = False
    gathered = [g[usable] for g in gathered]
    rows = rows[usable]
    for lo in range(0, rows.size, MERGE_BATCH):
        sel = rows[lo : lo + MERGE_BATCH]
        merged = np.atleast_2d(merge_scans([g[lo : lo + MERGE_BATCH] for g in gathered], geometry, beams))
        inverted[sel] = invert(merged)
        min_range[sel] = merged.min(axis=1)
    worst = np.max(np.stack(ages), axis=0) if ages else np.zeros(n, dtype=np.int64)
    return inverted, present, min_range, pa.array(worst, pa.int64(), mask=~present)


def _fixed_list(values: npt.NDArray[np.float32], valid: npt.NDArray[np.bool_]) -> pa.Array:
    beams = values.shape[1]
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1), pa.float32()), beams, mask=pa.array(~valid))


def _key_value(sess: IngestedSession, name: str) -> Any:
    if name == "session":
        return sess.name
    return sess.keys.get(name)


def _grid(loaded: LoadedSession, delay: int | DelayPath) -> pl.DataFrame:
    """Ticks at which every stream can have a sample: after each stream's first message (plus the delay for
    the delayed ones; a varying delay's largest) and up to its last (plus its smallest)."""
    if isinstance(delay, DelayPath):
        late, early = int(np.ceil(delay.delay_ns.max())), int(np.floor(delay.delay_ns.min()))
    else:
        late = early = delay
    starts, ends = [], []
    for s in loaded.streams:
        t = s.times
        if t.size == 0:
            continue
        delayed = s.plan.when == DELAYED
        starts.append(int(t[0]) + (late if delayed else 0))
        ends.append(int(t[-1]) + (early if delayed else 0))
    sess = loaded.sess
    if not starts or max(starts) > min(ends):
        raise DataError(
            f"session {sess.name!r}: its streams never overlap in time, so the grid is empty",
            path=sess.folder,
            fix="check the log covers every protocol topic at once",
        )
    grid = make_grid(max(starts), min(ends), loaded.plan.period_ns)
    if grid.height == 0:
        raise DataError(
            f"session {sess.name!r}: the streams overlap for less than one grid period",
            path=sess.folder,
            fix="record a longer session",
        )
    return grid


def _take(frame: pl.DataFrame, columns: list[str], idx: npt.NDArray[np.int64]) -> dict[str, pa.Array]:
    """``columns`` of ``frame`` at rows ``idx`` (null where ``idx`` is -1)."""
    table = frame.select(columns).to_arrow()
    where = pa.array(np.maximum(idx, 0), pa.int64(), mask=idx < 0)
    return {c: table.column(c).combine_chunks().take(where) for c in columns}


def feature_times(
    loaded: LoadedSession, ticks: npt.NDArray[np.int64], delay: int | DelayPath
) -> npt.NDArray[np.int64]:
    """When the delayed streams are sampled for each tick: the target's own sample time minus the delay (the
    tick minus the delay where the tick has no fresh target sample; a varying delay taken at that time).
    Never after the tick."""
    target = loaded.target_stream()
    anchor = ticks.copy()
    if target is not None:
        idx, _ = latest_at_or_before(target.times, ticks, target.plan.max_age_ns)
        have = idx >= 0
        anchor[have] = target.times[idx[have]]
    if isinstance(delay, DelayPath):
        varying: npt.NDArray[np.int64] = anchor - np.maximum(delay.at(anchor), 0)
        return varying
    out: npt.NDArray[np.int64] = anchor - np.int64(delay)
    return out


def sample_session(
    loaded: LoadedSession, delay: int | DelayPath, alignment: dict[str, Any] | None = None
) -> SyncResult:
    """Run the sampling plan over one loaded session with the demonstrator's delay: ``delay`` ns, or a
    :class:`~ladpipe.sync.varying.DelayPath` (the sampling plan then records its mean)."""
    sess, protocol = loaded.sess, loaded.protocol
    grid = _grid(loaded, delay)
    ticks = grid.get_column("t_ns").to_numpy()
    n = ticks.size
    query = feature_times(loaded, ticks, delay)
    delay_ns = round(float(delay.delay_ns.mean())) if isinstance(delay, DelayPath) else delay
    columns: dict[str, Any] = {"t_ns": ticks, "features_t_ns": query}
    types = {f.name: f.type for f in synced_schema(protocol.scan_beams)}
    for name, _ in KEY_COLUMNS:
        value = _key_value(sess, name)
        columns[name] = pa.array([value] * n, types[name]) if value is not None else pa.nulls(n, types[name])
    unusable: dict[str, int] = {}
    inverted, present, min_range, scan_age = merged_scans(loaded, query, unusable)
    columns["scan"] = _fixed_list(inverted, present)
    columns["min_range"] = pa.array(
        np.where(present, min_range, np.nan), pa.float32(), mask=~present | ~np.isfinite(min_range)
    )
    values: dict[str, pa.Array] = {}
    ages: dict[str, pa.Array] = {"scans": scan_age}
    coverage: dict[str, float] = {"scans": float(present.mean())}
    for s in loaded.streams:
        if s.role == "scans":
            continue
        at = query if s.plan.when == DELAYED else ticks
        idx, age = latest_at_or_before(s.times, at, s.plan.max_age_ns)
        values.update(_take(s.frame, list(s.plan.columns), idx))
        ages[s.role] = pa.array(age, pa.int64(), mask=idx < 0)
        coverage[s.role] = float(np.mean(idx >= 0))
    if "odom" in protocol.topics and "_qw" in values:
        q = {k: values[k].to_numpy(zero_copy_only=False) for k in ("_qx", "_qy", "_qz", "_qw")}
        yaw = quaternion_yaw(q["_qx"], q["_qy"], q["_qz"], q["_qw"])
        values["yaw"] = pa.array(yaw, pa.float64(), mask=values["_qw"].is_null().to_numpy(zero_copy_only=False))
    for name in STREAM_COLUMNS:
        columns[name] = values[name].cast(types[name]) if name in values else pa.nulls(n, types[name])
    columns["gaze_ok"] = _gaze_ok(columns, ages.get("gaze"), loaded.plan, n)
    for role in AGE_ROLES:
        columns[f"age_{role}_ns"] = ages.get(role, pa.nulls(n, pa.int64()))
    table = pa.Table.from_pydict(columns, schema=synced_schema(protocol.scan_beams))
    diagnostics = _diagnostics(
        sess,
        protocol,
        loaded.streams,
        table=table,
        coverage=coverage,
        scanners=[
            {"topic": t, "frame_id": loaded.frames[t], **asdict(loaded.geometry[t])}
            for t in protocol.scan_topics
            if t in loaded.geometry
        ],
    )
    diagnostics["unusable_scans"] = unusable
    diagnostics["alignment"] = {"delay_ms": delay_ns / 1e6, **(alignment or {})}
    diagnostics["sampling"] = loaded.plan.with_delay(delay_ns).to_dict()
    return SyncResult(table, diagnostics)


def _gaze_ok(columns: dict[str, Any], age: pa.Array | None, plan: SamplingPlan, n: int) -> pa.Array:
    """Gaze usable at a tick by the plan's gaze rule (present, valid, fresh, confident)."""
    if age is None or plan.gaze is None:
        return pa.nulls(n, pa.bool_())
    gaze = pl.DataFrame({c: pl.from_arrow(columns[c]) for c in ("gaze_yaw", "gaze_valid", "gaze_confidence")})
    codes = gaze_codes(plan.gaze, gaze, pl.Series(pl.from_arrow(age)))
    return pa.array(codes == 0, pa.bool_())


def _diagnostics(
    sess: IngestedSession,
    protocol: Protocol,
    streams: list[_Stream],
    *,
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
        },
        "coverage": {k: round(v, 6) for k, v in coverage.items()},
        "scanners": scanners,  # layout + mount of each scanner, in protocol order: what the chair must merge alike
        "topics": topics,
        "absent": sorted(
            {*protocol.scan_topics, *(protocol.topic(r) for r in protocol.stream_roles() if r != "scans")}
            - {s.topic for s in streams}
        ),
        "clock_offsets": {s.topic: s.clock["fit"] for s in streams if s.clock["remote"]},
        "clock_faults": [f"{s.topic}: {f}" for s in streams for f in s.clock["faults"]],
        "clock_dropped": {s.topic: s.clock["dropped"] for s in streams if s.clock["dropped"]},
        "gaze_failure_share": None
        if table.column("gaze_ok").null_count == n
        else round(float(1.0 - np.mean(gaze_ok.astype(bool))), 6),
        "help_share": None
        if help_col.null_count == n
        else round(float(np.mean(help_col.fill_null(False).to_numpy(zero_copy_only=False))), 6),
    }
