"""A ladpipe dataset as a LeRobot dataset (format ``v3.0``), for robot-learning tooling that loads
``LeRobotDataset``.

One frame per kept grid tick: ``observation.state`` is the feature vector in protocol order (scan bins first,
named like ladpipe's feature names), ``action`` the target(s), plus ladpipe's sample ``weight``. An episode is a
run of consecutive grid ticks of one session: where the dataset dropped ticks (gaze failures, stale streams) the
session is split, so that within every episode ``timestamp == frame_index / fps``, the invariant LeRobot's own
writer keeps and its ``delta_timestamps`` rely on (a query ``delta`` seconds from frame ``i`` reads the frame at
position ``i + round(delta * fps)`` of the episode, padding outside it). ``meta/episodes`` names each episode's
session, its place in the session (``segment``, ``session_offset_s``, ``start_t_ns`` on the dataset's clock) and
the hole before it (``gap_before_s``), and the reaction delay its features were sampled with (``delay_ms``).
Episodes are ordered train first, then test, so ``info.json``'s ``splits`` are the course split as LeRobot's
``"start:end"`` episode ranges. ``meta/stats.json`` covers the train split only (a policy normalised with it has
seen nothing of the test course), aggregated as LeRobot aggregates (``ladpipe.interop.lerobot_stats``); every
episode's own statistics are in ``meta/episodes``. ``info.json``'s ``ladpipe`` section records how the frames
were sampled: the alignment delays and each stream's maximum age, from the dataset's ``info.json`` and the
protocol's sampling plan. The layout and field names follow lerobot 0.4.4's ``lerobot.datasets.utils`` (the last
release for Python 3.11): path templates, ``DEFAULT_FEATURES``, the episode table's columns, the stats keys.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ladpipe.errors import DataError
from ladpipe.interop.lerobot_stats import aggregate_stats, episode_stats, stats_json
from ladpipe.io import atomic_dir, claim, write_json

__all__ = ["CODEBASE_VERSION", "LeRobotExport", "export_lerobot"]

CODEBASE_VERSION = "v3.0"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
_SPLIT_ORDER = ("train", "test")
#: How ``info.json`` describes the statistics, for a reader comparing them with LeRobot's.
STATS_NOTE = (
    "as lerobot 0.4.4's compute_stats: per episode min, max, mean, std, count and q01-q99 from a 5000-bin "
    "histogram; stats.json aggregates the train split's episodes as aggregate_stats does (each quantile the "
    "count-weighted mean of the episodes' quantiles); mean and std are float64 moments where lerobot computes "
    "sqrt(E[x^2] - E[x]^2) in float32, which loses the std of a column whose spread is far below its mean"
)
EPISODE_NOTE = (
    "a run of consecutive grid ticks of one session: a session is split where the dataset dropped ticks, so "
    "timestamp == frame_index / fps within every episode (meta/episodes: session, segment, session_offset_s, "
    "gap_before_s, start_t_ns, delay_ms)"
)


@dataclass(frozen=True)
class LeRobotExport:
    """What :func:`export_lerobot` wrote: the folder, episodes, frames, the split's episode ranges and how many
    sessions the episodes came from."""

    root: Path
    episodes: int
    frames: int
    splits: dict[str, str]
    sessions: int


@dataclass(frozen=True)
class _Episode:
    """One run of consecutive grid ticks: dataset rows ``[lo, hi)`` of ``session``, its ``segment`` number
    within the session, its first tick counted from the session's first (``offset``), how many grid ticks are
    missing between the session's previous episode and this one (``dropped``), and its first tick's time."""

    session: Mapping[str, Any]
    lo: int
    hi: int
    segment: int
    offset: int
    dropped: int
    start_ns: int


def export_lerobot(dataset_dir: Path, out: Path, *, robot_type: str = "smart-wheelchair",
                   protocol: str | Path | None = None) -> LeRobotExport:
    """Write the ladpipe dataset in ``dataset_dir`` as a LeRobot v3.0 dataset folder ``out`` (replaced whole,
    never half-written). ``protocol``: the protocol the dataset was built with (a name in ``pipelines/`` or a
    file), for its sampling plan; by default the one ``info.json`` names."""
    from ladpipe.dataset import load_dataset
    from ladpipe.dataset.layout import SESSIONS_FILE
    from ladpipe.dataset.load import read_dataset_json

    claim(out, inputs=[dataset_dir])  # refused before any work (atomic_dir checks again at the swap)
    data = load_dataset(dataset_dir)
    sessions = read_dataset_json(dataset_dir / SESSIONS_FILE)["sessions"]
    rate = float(data.info["rate_hz"])
    if rate != round(rate) or rate <= 0:
        raise DataError(f"grid rate {rate} Hz is not a whole number of frames per second",
                        path=dataset_dir, fix="LeRobot needs an integer fps: use a protocol with a whole-Hz grid")
    fps = round(rate)
    sampling = _sampling(dataset_dir, data.info, protocol)
    ordered = sorted(sessions, key=lambda s: (_rank(str(s["split"])), int(s["from_row"])))
    ordered = [s for s in ordered if int(s["rows"]) > 0]
    if not ordered:
        raise DataError("the dataset has no rows", path=dataset_dir, fix="rebuild it with `ladpipe dataset`")
    episodes = [e for s in ordered for e in _segments(s, data.t_ns, fps, dataset_dir)]
    rows = np.concatenate([np.arange(e.lo, e.hi) for e in episodes])
    state = data.X[rows].astype(np.float32)
    action = data.y[rows].reshape(len(rows), -1).astype(np.float32)
    if not (np.isfinite(state).all() and np.isfinite(action).all()):
        raise DataError("the dataset holds non-finite features or targets", path=dataset_dir,
                        fix="rebuild it with `ladpipe dataset`, which drops such ticks")
    tasks = sorted({_task(s) for s in ordered})
    columns = _frames(episodes, tasks, fps)
    columns["observation.state"] = state
    columns["action"] = action
    columns["weight"] = data.weight[rows].astype(np.float32)
    features = _features(data.feature_names, data.target_names)
    delays = _delays(data.info)
    per_episode = _episode_stats(episodes, columns, features, fps)
    table = _episodes(episodes, columns, tasks, per_episode, delays=delays, fps=fps)
    splits = _splits(episodes)
    n_train = int(splits.get("train", "0:0").split(":")[1])
    info = {
        "codebase_version": CODEBASE_VERSION, "robot_type": robot_type, "total_episodes": len(episodes),
        "total_frames": len(rows), "total_tasks": len(tasks), "chunks_size": 1000, "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200, "fps": fps, "splits": splits, "data_path": DATA_PATH,
        "video_path": None, "features": features,
        "ladpipe": {"dataset_hash": data.info["dataset_hash"], "protocol": data.info.get("protocol"),
                    "units": {f["name"]: f.get("unit", "") for f in data.info.get("features", [])},
                    "target_units": {t["name"]: t.get("unit", "") for t in data.info.get("target", [])},
                    "clock": data.info.get("clock"), "episode": EPISODE_NOTE, "sessions": len(ordered),
                    "stats_over": "train split episodes", "stats": STATS_NOTE,
                    "alignment": _alignment(data.info, delays), "sampling": sampling,
                    "filters": data.info.get("filters")},
    }
    with atomic_dir(out, inputs=[dataset_dir]) as tmp:
        _write_table(tmp / DATA_PATH.format(chunk_index=0, file_index=0), columns, features)
        _write_table(tmp / EPISODES_PATH.format(chunk_index=0, file_index=0), table, None)
        _write_tasks(tmp / TASKS_PATH, tasks)
        write_json(tmp / STATS_PATH, stats_json(aggregate_stats(per_episode[:n_train])))
        write_json(tmp / INFO_PATH, info)
    return LeRobotExport(out, len(episodes), len(rows), splits, len(ordered))


def _rank(split: str) -> int:
    return _SPLIT_ORDER.index(split) if split in _SPLIT_ORDER else len(_SPLIT_ORDER)


def _task(session: Mapping[str, Any]) -> str:
    return f"assist the wheelchair driver on course {session.get('course')}"


def _segments(session: Mapping[str, Any], t_ns: npt.NDArray[np.int64], fps: int, path: Path) -> list[_Episode]:
    """The session's rows cut into runs of consecutive grid ticks (a tick is ``1/fps``; ticks are counted from
    the session's first, rounded to the nearest)."""
    lo, hi = int(session["from_row"]), int(session["to_row"])
    t = t_ns[lo:hi]
    ticks = np.rint((t - t[0]) * (fps / 1e9)).astype(np.int64)
    steps = np.diff(ticks)
    if (steps < 1).any():
        raise DataError(f"session {session['session']!r}: grid ticks repeat or go back in time", path=path,
                        fix="rebuild it with `ladpipe dataset`")
    bounds = [0, *(np.flatnonzero(steps != 1) + 1).tolist(), len(t)]
    return [
        _Episode(session, lo + a, lo + b, j, int(ticks[a]), int(ticks[a] - ticks[a - 1] - 1) if a else 0,
                 int(t[a]))
        for j, (a, b) in enumerate(itertools.pairwise(bounds))
    ]


def _frames(episodes: Sequence[_Episode], tasks: list[str], fps: int) -> dict[str, npt.NDArray[Any]]:
    lengths = np.array([e.hi - e.lo for e in episodes])
    frame_index = np.arange(lengths.sum()) - np.repeat(np.cumsum(lengths) - lengths, lengths)
    return {
        "timestamp": (frame_index / fps).astype(np.float32),
        "frame_index": frame_index,
        "episode_index": np.repeat(np.arange(len(episodes)), lengths),
        "index": np.arange(lengths.sum()),
        "task_index": np.repeat([tasks.index(_task(e.session)) for e in episodes], lengths).astype(np.int64),
    }


def _features(names: Sequence[str], targets: Sequence[str]) -> dict[str, dict[str, Any]]:
    return {
        "observation.state": {"dtype": "float32", "shape": [len(names)], "names": list(names)},
        "action": {"dtype": "float32", "shape": [len(targets)], "names": list(targets)},
        "weight": {"dtype": "float32", "shape": [1], "names": None},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }


def _episode_stats(episodes: Sequence[_Episode], columns: Mapping[str, npt.NDArray[Any]],
                   features: Mapping[str, Any], fps: int) -> list[dict[str, Any]]:
    """Each episode's LeRobot statistics, over the values as LeRobot's writer holds them: its ``timestamp`` is
    ``frame_index / fps`` in float64 (Python floats), stored as float32."""
    values = {name: columns[name] for name in features} | {"timestamp": columns["frame_index"] / fps}
    out, lo = [], 0
    for e in episodes:
        hi = lo + e.hi - e.lo
        out.append(episode_stats({name: v[lo:hi] for name, v in values.items()}))
        lo = hi
    return out


def _episodes(episodes: Sequence[_Episode], columns: Mapping[str, npt.NDArray[Any]], tasks: list[str],
              stats: Sequence[Mapping[str, Any]], *, delays: Mapping[str, float | None],
              fps: int) -> dict[str, list[Any]]:
    """The episode table: LeRobot's columns (where each episode's frames are, its tasks and statistics) plus
    where it came from: the session's keys, its segment, offset and the gap before it, its first tick's time
    and the reaction delay its features were sampled with."""
    table: dict[str, list[Any]] = {}
    lo = 0
    for i, (e, stat) in enumerate(zip(episodes, stats, strict=True)):
        hi = lo + e.hi - e.lo
        s = e.session
        row: dict[str, Any] = {
            "episode_index": i, "tasks": [tasks[int(columns["task_index"][lo])]], "length": hi - lo,
            "data/chunk_index": 0, "data/file_index": 0, "dataset_from_index": lo, "dataset_to_index": hi,
            "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
            **{k: str(s.get(k) if s.get(k) is not None else "") for k in ("session", "split", "course", "track")},
            "segment": e.segment, "session_offset_s": e.offset / fps, "gap_before_s": e.dropped / fps,
            "start_t_ns": e.start_ns,
            "delay_ms": delays.get(str(s["session"])),
        }
        for name, values in stats_json(stat).items():
            row |= {f"stats/{name}/{k}": v for k, v in values.items()}
        for k, v in row.items():
            table.setdefault(k, []).append(v)
        lo = hi
    return table


def _splits(episodes: Sequence[_Episode]) -> dict[str, str]:
    out: dict[str, str] = {}
    for i, e in enumerate(episodes):
        split = str(e.session["split"])
        lo = int(out[split].split(":")[0]) if split in out else i
        out[split] = f"{lo}:{i + 1}"
    return out


def _delays(info: Mapping[str, Any]) -> dict[str, float | None]:
    """Each session's reaction delay (ms): its features were sampled that long before its target."""
    sessions = (info.get("alignment") or {}).get("sessions") or {}
    return {str(name): (None if rec.get("delay_ms") is None else float(rec["delay_ms"]))
            for name, rec in sessions.items()}


def _alignment(info: Mapping[str, Any], delays: Mapping[str, float | None]) -> dict[str, Any]:
    """The dataset's alignment record without its per-delay curves: mode, rule, each session's delay and each
    demonstrator's estimate."""
    a = info.get("alignment") or {}
    demonstrators = {str(name): {k: v for k, v in rec.items() if k != "curve"}
                     for name, rec in (a.get("demonstrators") or {}).items()}
    return {"mode": a.get("mode"), "rule": a.get("rule"), "chair": a.get("chair"),
            "protocol_delay_ms": a.get("delay_ms"), "delay_ms": dict(delays), "demonstrators": demonstrators}


def _sampling(dataset_dir: Path, info: Mapping[str, Any], spec: str | Path | None) -> dict[str, Any]:
    """The protocol's sampling plan as the export records it: the grid period and, per stream, its topics,
    maximum age, whether it is taken at the tick or delayed, and whether it is a held state. The protocol is
    ``spec``, or the one the dataset names; either must be the one it was built with (name and version)."""
    from ladpipe.dataset.load import dataset_protocol
    from ladpipe.sync.plan import compile_plan

    protocol = dataset_protocol(dataset_dir, info, spec)
    plan = compile_plan(protocol)
    return {"period_ms": plan.period_ns / 1e6,
            "streams": {s.role: {"topics": list(s.topics), "max_age_ms": s.max_age_ns / 1e6, "when": s.when,
                                 "state": s.state} for s in plan.streams}}


def _write_table(path: Path, columns: Mapping[str, Any], features: Mapping[str, Any] | None) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    arrays = {}
    for name, values in columns.items():
        shape = (features or {}).get(name, {}).get("shape")
        if shape and shape != [1]:  # a vector feature: fixed-size list, as `datasets` stores a Sequence
            flat = np.ascontiguousarray(values).reshape(-1)
            arrays[name] = pa.FixedSizeListArray.from_arrays(pa.array(flat), int(shape[0]))
        else:
            arrays[name] = pa.array(np.asarray(values).reshape(len(values)) if features else values)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(arrays), path)


def _write_tasks(path: Path, tasks: list[str]) -> None:
    """``meta/tasks.parquet`` as pandas writes LeRobot's task frame: ``task_index`` indexed by the task text."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    index = "__index_level_0__"
    pandas_meta = {
        "index_columns": [index],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
             "metadata": None},
            {"name": None, "field_name": index, "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), index: pa.array(tasks, pa.large_string())})
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table.replace_schema_metadata({"pandas": json.dumps(pandas_meta)}), path)
