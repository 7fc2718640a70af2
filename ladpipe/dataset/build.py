"""The ``dataset`` stage: synced sessions -> filtered, weighted, split samples plus validated metadata."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from ladpipe.dataset.filters import GAZE_REASONS, drop_reasons
from ladpipe.dataset.floor import measured_floor, noise_floor
from ladpipe.dataset.layout import (
    DATA_FILE,
    FORMAT,
    FORMAT_VERSION,
    INFO_FILE,
    QUALITY_FILE,
    SESSIONS_FILE,
    STATS_FILE,
    TRAINING_DELAY_FILE,
    UNITS,
)
from ladpipe.dataset.stats import feature_stats
from ladpipe.errors import DataError, FormatError, UsageError
from ladpipe.io import atomic_dir, claim, read_json, sha256_file, write_json
from ladpipe.protocol import Protocol, load_protocol
from ladpipe.runtime.features import FeatureSpec, feature_matrix
from ladpipe.sessions import no_demonstrator
from ladpipe.sync.plan import compile_plan
from ladpipe.sync.stage import TRAINING_DELAY_DIR

__all__ = ["build_dataset", "feature_spec"]

SYNCED_META_KEY = b"ladpipe.synced"
DIAGNOSTICS_SUFFIX = ".sync.json"
KEY_COLUMNS = ("session", "course", "day", "role", "track", "lap")


@dataclass
class _Session:
    name: str
    path: Path
    frame: pl.DataFrame
    keys: dict[str, Any]
    meta: dict[str, Any]
    diagnostics: dict[str, Any] | None


def feature_spec(protocol: Protocol) -> FeatureSpec:
    """The protocol's features as a :class:`FeatureSpec` (scan block first, then scalars in order)."""
    return FeatureSpec.from_features(protocol.features, beams=protocol.scan_beams, directions=protocol.scan_directions)


def _read_synced(path: Path) -> _Session:
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException) as err:
        raise FormatError(f"cannot read synced table: {err}", path=path, fix="rerun `ladpipe sync`") from err
    raw_meta = (table.schema.metadata or {}).get(SYNCED_META_KEY)
    meta: dict[str, Any] = json.loads(raw_meta) if raw_meta else {}
    diag_path = path.with_name(path.stem + DIAGNOSTICS_SUFFIX)
    diagnostics = read_json(diag_path, fix="rerun `ladpipe sync`", missing_ok=True, error=FormatError)
    frame = pl.from_arrow(table)
    assert isinstance(frame, pl.DataFrame)
    keys = dict(meta.get("keys") or {})
    if frame.height:
        for k in KEY_COLUMNS:
            if k in frame.columns and k not in keys:
                keys[k] = frame.get_column(k)[0]
    name = str(meta.get("session") or keys.get("session") or path.stem)
    return _Session(name, path, frame, keys, meta, diagnostics)


def _check(sess: _Session, protocol: Protocol, needed: list[str]) -> None:
    missing = [
        c
        for c in needed
        if c not in sess.frame.columns
        or (sess.frame.height and sess.frame.get_column(c).null_count() == sess.frame.height)
    ]
    unusable = {t: n for t, n in ((sess.diagnostics or {}).get("unusable_scans") or {}).items() if n}
    if "scan" in missing and unusable:
        raise DataError(
            f"session {sess.name!r}: no tick has a usable scan (scans with no real reading or an impossible "
            f"geometry, per scanner: {unusable})",
            path=sess.path,
            fix="check the scanners' recording: their ranges, angle_increment and range limits",
        )
    if missing:
        raise DataError(
            f"protocol {protocol.name!r} needs {', '.join(missing)} but session {sess.name!r} has no "
            f"such stream on its grid",
            path=sess.path,
            fix="record the stream, or sync with the protocol that names it",
        )
    synced_with = sess.meta.get("protocol")
    if synced_with is not None and synced_with != protocol.name:
        raise DataError(
            f"session {sess.name!r} was synced with protocol {synced_with!r}, not {protocol.name!r}",
            path=sess.path,
            fix=f"rerun `ladpipe sync --protocol {protocol.name}`",
        )
    if sess.frame.height == 0:
        raise DataError(
            f"session {sess.name!r} is empty (no grid ticks)",
            path=sess.path,
            fix="drop it from sessions.yaml or re-record it",
        )


def _mean(series: pl.Series) -> float:
    """Mean of a numeric or boolean series (0 when empty)."""
    return float(cast(float, series.cast(pl.Float64).mean()) or 0.0)


def build_dataset(
    synced: str | Path,
    out: str | Path,
    protocol: Protocol | str | Path,
    *,
    help_weight: float = 1.0,
) -> Path:
    """Filter, weight and split every synced session into ``out`` (replaced whole, or not at all).

    ``protocol``: a loaded :class:`Protocol`, a name in ``pipelines/`` or a protocol file; ``help_weight``:
    the weight of samples where the driver asked for help. Sessions split by the protocol's courses (or laps);
    every course's fold is recorded for the sweep's leave-one-course-out score::

        from ladpipe.dataset import build_dataset
        folder = build_dataset("data/synced", "data/dataset", "generalisation-2019", help_weight=2.0)
        print((folder / "info.json").read_text())
    """
    synced, out = Path(synced), Path(out)
    claim(out, inputs=[synced])  # refused before any work (atomic_dir checks again at the swap)
    protocol = protocol if isinstance(protocol, Protocol) else load_protocol(protocol)
    if not math.isfinite(help_weight) or help_weight <= 0:
        raise UsageError(f"help weight must be a positive number, got {help_weight}", fix="e.g. --help-weight 2")
    paths = sorted(p for p in synced.glob("*.parquet") if not p.name.startswith(".")) if synced.is_dir() else []
    if not paths:
        raise DataError("no synced sessions (*.parquet)", path=synced, fix="run `ladpipe sync` first")
    spec = feature_spec(protocol)
    plan = compile_plan(protocol)
    has_gaze = plan.gaze is not None
    has_help = "help" in protocol.topics
    needed = list(
        dict.fromkeys(
            [
                *(["scan"] if spec.scan else []),
                *spec.scalars,
                *protocol.target,
                *(["help"] if has_help else []),
            ]
        )
    )
    kept: list[pl.DataFrame] = []
    again: list[pl.DataFrame] = []  # test sessions sampled with the training delay, where a path was used
    quality: dict[str, Any] = {}
    rows_info: dict[str, dict[str, Any]] = {}
    courses: set[str] = set()
    missing: dict[str, float] = {}  # per stream: grid ticks without a sample, over the kept sessions
    kept_ticks = 0
    for path in paths:
        sess = _read_synced(path)
        which, why = protocol.split.assign(sess.keys)
        if which is not None and no_demonstrator(sess.keys):
            which, why = None, "recorded without a demonstrator (demonstrator: none), so it has no target"
        q: dict[str, Any] = {
            "ticks": sess.frame.height,
            "split": which,
            "why": why,
            "sync": _sync_summary(sess.diagnostics),
            "sim": (sess.keys.get("sim") or None),
        }
        quality[sess.name] = q
        if which is None:
            continue
        coverage = (sess.diagnostics or {}).get("coverage") or {}
        q["missing_tick_share"] = {role: round(1.0 - float(c), 6) for role, c in sorted(coverage.items())}
        for role, c in coverage.items():
            missing[role] = missing.get(role, 0.0) + (1.0 - float(c)) * sess.frame.height
        kept_ticks += sess.frame.height
        _check(sess, protocol, needed)
        frame = sess.frame.with_columns(drop_reasons(sess.frame, plan, needed))
        reasons = frame.get_column("_drop").drop_nulls().value_counts(sort=True, name="n")
        dropped = {str(r): int(c) for r, c in reasons.sort("_drop").iter_rows()}
        gaze_failed = sum(dropped.get(r, 0) for r in GAZE_REASONS)
        q.update({"dropped": dropped, "gaze_failure_share": gaze_failed / frame.height if has_gaze else None})
        if has_gaze and gaze_failed == frame.height:
            raise DataError(
                f"session {sess.name!r}: every gaze estimate failed ({dropped})",
                path=sess.path,
                fix="check the gaze tracker and filters.gaze in the protocol",
            )
        frame = frame.filter(pl.col("_drop").is_null()).drop("_drop")
        if frame.height == 0:
            raise DataError(
                f"session {sess.name!r}: no samples left after filtering ({dropped})",
                path=sess.path,
                fix="check the session's streams in its .sync.json diagnostics",
            )
        q["rows"] = frame.height
        q["help_share"] = _mean(frame.get_column("help")) if has_help else None
        courses.add(str(sess.keys.get("course")))
        rows_info[sess.name] = {
            "rows": frame.height,
            "split": which,
            "keys": sess.keys,
            "scanners": (sess.diagnostics or {}).get("scanners"),
            "alignment": (sess.diagnostics or {}).get("alignment"),
        }
        kept.append(frame.with_columns(pl.lit(which).alias("split")))
        steady = synced / TRAINING_DELAY_DIR / path.name
        if which == "test" and steady.is_file():
            other = _read_synced(steady).frame
            other = other.with_columns(drop_reasons(other, plan, needed)).filter(pl.col("_drop").is_null())
            again.append(other.drop("_drop").with_columns(pl.lit(which).alias("split")))
    if not kept:
        raise DataError(
            "every session is excluded by the protocol's split",
            path=synced,
            fix=f"check split in {protocol.source or 'the protocol'} against sessions.yaml",
        )
    return _write(
        out,
        protocol,
        spec,
        kept=kept,
        quality=quality,
        missing={role: round(m / kept_ticks, 6) for role, m in sorted(missing.items())} if kept_ticks else {},
        rows_info=rows_info,
        courses=sorted(courses),
        help_weight=help_weight,
        synced=synced,
        again=again,
    )


def _sync_summary(diag: dict[str, Any] | None) -> dict[str, Any] | None:
    if diag is None:
        return None
    topics = {
        t: {
            k: v.get(k)
            for k in (
                "rate_hz",
                "gaps",
                "max_gap_ns",
                "gap_total_ns",
                "out_of_order_log",
                "out_of_order_stamp",
                "duplicates",
                "count",
            )
        }
        for t, v in diag.get("topics", {}).items()
    }
    return {
        "topics": topics,
        "clock_offsets": diag.get("clock_offsets", {}),
        "clock_faults": diag.get("clock_faults", []),
        "clock_dropped": diag.get("clock_dropped", {}),
        "coverage": diag.get("coverage"),
        "unusable_scans": diag.get("unusable_scans"),
        "gaze_failure_share": diag.get("gaze_failure_share"),
        "help_share": diag.get("help_share"),
    }


def _write(
    out: Path,
    protocol: Protocol,
    spec: FeatureSpec,
    *,
    kept: list[pl.DataFrame],
    quality: dict[str, Any],
    missing: dict[str, float],
    rows_info: dict[str, dict[str, Any]],
    courses: list[str],
    help_weight: float,
    synced: Path,
    again: list[pl.DataFrame],
) -> Path:
    fold_of = {c: i for i, c in enumerate(courses)}
    frame = pl.concat(kept, how="vertical_relaxed")
    has_help = "help" in protocol.topics
    if has_help and not frame.get_column("help").any():
        raise DataError(
            "the driver never requested help in any session, so help weights cannot apply",
            path=synced,
            fix=f"check topics.help in {protocol.source or 'the protocol'} and the logs",
        )
    n_train = int((frame.get_column("split") == "train").sum())
    if n_train in (0, frame.height):
        empty = "train" if n_train == 0 else "test"
        raise DataError(
            f"the {empty} split is empty",
            path=synced,
            fix=f"sessions.yaml needs a {empty} course listed in the protocol's split",
        )
    data = _columns(frame, protocol, spec, fold_of, help_weight)
    X = _features(data, spec)
    y = data.select(protocol.target).cast(pl.Float64).to_numpy()
    y = y[:, 0] if y.shape[1] == 1 else y
    train = (data.get_column("split") == "train").to_numpy()
    stats = feature_stats(X[train], y[train], spec.n_scan, spec.scalars, protocol.target)
    stats["split"] = "train"
    sessions, lo = [], 0
    for name, r in rows_info.items():
        keys = r["keys"]
        sessions.append(
            {
                "session": name,
                "from_row": lo,
                "to_row": lo + r["rows"],
                "rows": r["rows"],
                "split": r["split"],
                "fold": fold_of[str(keys.get("course"))],
                **{k: keys.get(k) for k in ("course", "day", "role", "track", "lap", "driver", "demonstrator")},
            }
        )
        lo += r["rows"]
    with atomic_dir(out, inputs=[synced]) as tmp:
        pq.write_table(data.to_arrow(), tmp / DATA_FILE, compression="zstd", row_group_size=65536)
        digest = sha256_file(tmp / DATA_FILE)
        info = _info(
            protocol,
            spec,
            data,
            digest=digest,
            help_weight=help_weight,
            courses=courses,
            rows_info=rows_info,
        )
        if again:
            steady = _columns(pl.concat(again, how="vertical_relaxed"), protocol, spec, fold_of, help_weight)
            pq.write_table(steady.to_arrow(), tmp / TRAINING_DELAY_FILE, compression="zstd", row_group_size=65536)
            info["alignment"]["test_with_training_delay"] = {
                "file": TRAINING_DELAY_FILE,
                "sha256": sha256_file(tmp / TRAINING_DELAY_FILE),
                "rows": steady.height,
                "sessions": steady.get_column("session").unique(maintain_order=True).to_list(),
                "why": "the test sessions paired with the training courses' steady delay instead of their own "
                "path, so the sweep's test RMSE under that estimate is on record too",
            }
        write_json(tmp / INFO_FILE, info)
        write_json(tmp / STATS_FILE, stats)
        write_json(tmp / SESSIONS_FILE, {"format_version": FORMAT_VERSION, "sessions": sessions})
        totals = {
            "rows": data.height,
            "rows_train": int(train.sum()),
            "rows_test": int((~train).sum()),
            "help_share": _mean(data.get_column("help")),
            # per stream, the share of the kept sessions' grid ticks with no sample within tolerance
            "missing_tick_share": missing,
        }
        write_json(tmp / QUALITY_FILE, {"format_version": FORMAT_VERSION, "totals": totals, "sessions": quality})
    return out


def _columns(
    frame: pl.DataFrame, protocol: Protocol, spec: FeatureSpec, fold_of: dict[str, int], help_weight: float
) -> pl.DataFrame:
    """The dataset's columns of kept rows: help filled, weights, course folds, features and targets."""
    has_help = "help" in protocol.topics
    help_col = frame.get_column("help") if has_help else pl.Series("help", [False] * frame.height)
    frame = frame.with_columns(
        help_col.fill_null(False).alias("help"),
        pl.when(help_col.fill_null(False)).then(help_weight).otherwise(1.0).alias("weight"),
        pl.col("course").cast(pl.String).replace_strict(fold_of, return_dtype=pl.Int64).alias("fold"),
    )
    columns = [
        "t_ns",
        *KEY_COLUMNS,
        "split",
        "fold",
        "weight",
        "help",
        *(["scan"] if spec.scan else []),
        *dict.fromkeys(c for c in (*spec.scalars, *protocol.target) if c != "help"),
    ]
    return frame.select(columns)


def _features(data: pl.DataFrame, spec: FeatureSpec) -> np.ndarray[Any, np.dtype[np.float64]]:
    scan = None
    if spec.scan:
        scan = np.asarray(data.get_column("scan").to_numpy(), dtype=np.float32).reshape(data.height, spec.beams)
    scalars = {c: data.get_column(c).cast(pl.Float64).to_numpy() for c in spec.scalars}
    return feature_matrix(scan, scalars, spec)


def _with_truth(trajectory: dict[str, Any], sim: Any) -> dict[str, Any]:
    """A session's delay path, with the simulated demonstrator's wandering delay at its knots where known."""
    wander = sim.get("demonstrator_delay_wander") if isinstance(sim, dict) else None
    if wander is None:
        return trajectory
    from ladpipe.sim.reaction import delay_at  # the simulator's truth, nothing else of it

    link = float(sim.get("assist_latency_s") or 0.0)
    knots = np.asarray(trajectory["t_ns"], dtype=np.int64)
    truth = 1e3 * (delay_at(wander, knots - round(link * 1e9)) + link)  # knots are the commands' log times
    return {**trajectory, "truth_ms": [round(float(v), 1) for v in truth]}


def _alignment(protocol: Protocol, rows_info: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """How features and target were paired: each session's reaction delay, where it came from, its curve."""
    sessions: dict[str, Any] = {}
    by_demonstrator: dict[str, Any] = {}
    for name, r in rows_info.items():
        rec = r.get("alignment") or {}
        sim = r["keys"].get("sim")
        truth = None
        if isinstance(sim, dict) and sim.get("demonstrator_delay_s") is not None:
            # what the simulated demonstrator really waited, on the chair's log clock (plus the link)
            truth = 1e3 * (float(sim["demonstrator_delay_s"]) + float(sim.get("assist_latency_s") or 0.0))
        sessions[name] = {
            "delay_ms": rec.get("delay_ms"),
            "source": rec.get("source"),
            "demonstrator": rec.get("demonstrator", r["keys"].get("demonstrator")),
            "estimate": rec.get("session"),
            "truth_ms": truth,
        }
        if rec.get("trajectory") is not None:
            sessions[name]["trajectory"] = _with_truth(rec["trajectory"], sim)
        if rec.get("pooled") and rec.get("demonstrator") is not None:
            by_demonstrator[str(rec["demonstrator"])] = rec["pooled"]
    a = protocol.alignment
    derived = {c for st in compile_plan(protocol).streams if st.role in protocol.target_derived for c in st.columns}
    return {
        "mode": "auto" if a.auto else "fixed",
        "delay_ms": a.delay_ms,
        "candidates_ms": {"max": a.max_ms, "step": a.step_ms},
        "rule": "target at the tick; features as of the target's sample time minus the delay (latest sample at "
        "or before, ladpipe.runtime.sampling)",
        "chair": "the policy acts on the current inputs: the chair samples with no delay",
        "demonstrators": by_demonstrator,
        "sessions": sessions,
        # streams built from the target at the same instant, used as features with no delay: they carry it
        "carries_target": sorted(set(protocol.features) & derived) if a.delay_ms == 0.0 else [],
    }


def _info(
    protocol: Protocol,
    spec: FeatureSpec,
    data: pl.DataFrame,
    *,
    digest: str,
    help_weight: float,
    courses: list[str],
    rows_info: dict[str, dict[str, Any]],
) -> dict[str, Any]:
    features: list[dict[str, Any]] = []
    if spec.scan:
        features.append(
            {
                "name": "scan",
                "shape": [spec.n_scan],
                "dtype": "float32",
                "unit": UNITS["scan"],
                "columns": [0, spec.n_scan],
                "beams": spec.beams,
                "directions": spec.directions,
            }
        )
    for i, name in enumerate(spec.scalars):
        features.append(
            {
                "name": name,
                "shape": [1],
                "dtype": "float64",
                "unit": UNITS.get(name, ""),
                "columns": [spec.n_scan + i, spec.n_scan + i + 1],
            }
        )
    n_train = int((data.get_column("split") == "train").sum())
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "protocol": {
            "name": protocol.name,
            "version": protocol.version,
            "source": Path(protocol.source).name,
        },
        "rate_hz": protocol.rate_hz,
        "clock": protocol.clock,
        "features": features,
        "feature_spec": spec.to_dict(),
        "feature_names": list(spec.names),
        "n_scan": spec.n_scan,
        "target": [{"name": t, "shape": [1], "dtype": "float64", "unit": UNITS.get(t, "")} for t in protocol.target],
        "target_names": list(protocol.target),
        "bypass": dict(protocol.bypass),
        "weights": {"help": help_weight, "other": 1.0},
        "split": {
            "mode": "course",
            "key": protocol.split.key,
            # a lap split (the 2016 protocol) names its laps; a course split its courses
            "train": list(protocol.split.train_laps) if protocol.split.key == "lap" else list(protocol.split.train),
            "test": list(protocol.split.test_laps) if protocol.split.key == "lap" else list(protocol.split.test),
            "practice": list(protocol.split.practice_laps) if protocol.split.key == "lap" else [],
            "folds": {str(i): c for i, c in enumerate(courses)},
            "exclude_roles": list(protocol.split.exclude_roles),
        },
        "filters": {"gaze": {"max_age_ms": protocol.gaze_max_age_ms, "min_confidence": protocol.gaze_min_confidence}},
        "rows": data.height,
        "rows_train": n_train,
        "rows_test": data.height - n_train,
        "sessions": len(rows_info),
        "data_file": DATA_FILE,
        "dataset_hash": digest,
        "noise_floor": noise_floor(rows_info),
        # the achievable floor: the simulator's true function on these very rows (null for real recordings)
        "floor": measured_floor(data, protocol, rows_info),
        "alignment": _alignment(protocol, rows_info),
        # the scanners' layout and mounts as training saw them (from the first training session's /tf_static):
        # the artifact carries them so the chair merges its raw scans exactly as the pipeline did
        "scanners": next(
            (r["scanners"] for r in rows_info.values() if r["split"] == "train" and r.get("scanners")), None
        ),
    }
