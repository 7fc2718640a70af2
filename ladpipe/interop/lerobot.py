"""A ladpipe dataset as a LeRobot dataset (format ``v3.0``), for robot-learning tooling that loads
``LeRobotDataset``.

One episode per session, one frame per kept grid tick: ``observation.state`` is the feature vector in protocol
order (scan bins first, named like ladpipe's feature names), ``action`` the target(s), plus ladpipe's sample
``weight``. ``timestamp`` is seconds since the episode's first tick; where ticks were dropped (gaze failures) it
jumps by whole grid periods. Episodes are ordered train first, then test, so ``info.json``'s ``splits`` are the
course split as LeRobot's ``"start:end"`` episode ranges. ``meta/stats.json`` covers the train split only (a
policy normalised with it has seen nothing of the test course); every episode's own statistics are in
``meta/episodes``. The layout and field names follow lerobot 0.4.4's ``lerobot.datasets.utils`` (the last release
for Python 3.11): path templates, ``DEFAULT_FEATURES``, the episode table's columns, the stats keys.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ladpipe.errors import DataError
from ladpipe.io import atomic_dir, claim, write_json

__all__ = ["CODEBASE_VERSION", "LeRobotExport", "export_lerobot"]

CODEBASE_VERSION = "v3.0"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
#: The statistics LeRobot keeps per feature (``lerobot.datasets.compute_stats``), with its quantiles.
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
_SPLIT_ORDER = ("train", "test")

FloatArray = npt.NDArray[np.float32]


@dataclass(frozen=True)
class LeRobotExport:
    """What :func:`export_lerobot` wrote: the folder, episodes, frames and the split's episode ranges."""

    root: Path
    episodes: int
    frames: int
    splits: dict[str, str]


def export_lerobot(dataset_dir: Path, out: Path, *, robot_type: str = "smart-wheelchair") -> LeRobotExport:
    """Write the ladpipe dataset in ``dataset_dir`` as a LeRobot v3.0 dataset folder ``out`` (replaced whole,
    never half-written)."""
    from ladpipe.dataset import load_dataset
    from ladpipe.dataset.layout import SESSIONS_FILE
    from ladpipe.dataset.load import read_json_file

    claim(out, inputs=[dataset_dir])  # refused before any work (atomic_dir checks again at the swap)
    data = load_dataset(dataset_dir)
    sessions = read_json_file(dataset_dir / SESSIONS_FILE)["sessions"]
    rate = float(data.info["rate_hz"])
    if rate != round(rate) or rate <= 0:
        raise DataError(f"grid rate {rate} Hz is not a whole number of frames per second",
                        path=dataset_dir, fix="LeRobot needs an integer fps: use a protocol with a whole-Hz grid")
    ordered = sorted(sessions, key=lambda s: (_rank(str(s["split"])), int(s["from_row"])))
    ordered = [s for s in ordered if int(s["rows"]) > 0]
    if not ordered:
        raise DataError("the dataset has no rows", path=dataset_dir, fix="rebuild it with `ladpipe dataset`")
    rows = np.concatenate([np.arange(int(s["from_row"]), int(s["to_row"])) for s in ordered])
    state = data.X[rows].astype(np.float32)
    action = data.y[rows].reshape(len(rows), -1).astype(np.float32)
    if not (np.isfinite(state).all() and np.isfinite(action).all()):
        raise DataError("the dataset holds non-finite features or targets", path=dataset_dir,
                        fix="rebuild it with `ladpipe dataset`, which drops such ticks")
    tasks = sorted({_task(s) for s in ordered})
    columns = _frames(ordered, data.t_ns[rows], tasks, rate)
    columns["observation.state"] = state
    columns["action"] = action
    columns["weight"] = data.weight[rows].astype(np.float32)
    features = _features(data.feature_names, data.target_names)
    episodes = _episodes(ordered, columns, features, tasks)
    splits = _splits(ordered)
    train = columns["episode_index"] < int(splits.get("train", "0:0").split(":")[1])
    info = {
        "codebase_version": CODEBASE_VERSION, "robot_type": robot_type, "total_episodes": len(ordered),
        "total_frames": len(rows), "total_tasks": len(tasks), "chunks_size": 1000, "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200, "fps": round(rate), "splits": splits, "data_path": DATA_PATH,
        "video_path": None, "features": features,
        "ladpipe": {"dataset_hash": data.info["dataset_hash"], "protocol": data.info.get("protocol"),
                    "units": {f["name"]: f.get("unit", "") for f in data.info.get("features", [])},
                    "target_units": {t["name"]: t.get("unit", "") for t in data.info.get("target", [])},
                    "stats_over": "train split episodes"},
    }
    with atomic_dir(out, inputs=[dataset_dir]) as tmp:
        _write_table(tmp / DATA_PATH.format(chunk_index=0, file_index=0), columns, features)
        _write_table(tmp / EPISODES_PATH.format(chunk_index=0, file_index=0), episodes, None)
        _write_tasks(tmp / TASKS_PATH, tasks)
        write_json(tmp / STATS_PATH, _stats({k: v[train] for k, v in columns.items()}, features))
        write_json(tmp / INFO_PATH, info)
    return LeRobotExport(out, len(ordered), len(rows), splits)


def _rank(split: str) -> int:
    return _SPLIT_ORDER.index(split) if split in _SPLIT_ORDER else len(_SPLIT_ORDER)


def _task(session: Mapping[str, Any]) -> str:
    return f"assist the wheelchair driver on course {session.get('course')}"


def _frames(ordered: Sequence[Mapping[str, Any]], t_ns: npt.NDArray[np.int64], tasks: list[str],
            rate: float) -> dict[str, npt.NDArray[Any]]:
    lengths = np.array([int(s["rows"]) for s in ordered])
    starts = np.repeat(np.cumsum(lengths) - lengths, lengths)
    first = np.repeat(t_ns[np.cumsum(lengths) - lengths], lengths)
    ticks = np.rint((t_ns - first) * rate / 1e9)  # whole grid periods: the timestamp is exact in float32
    return {
        "timestamp": (ticks / rate).astype(np.float32),
        "frame_index": np.arange(len(t_ns)) - starts,
        "episode_index": np.repeat(np.arange(len(ordered)), lengths),
        "index": np.arange(len(t_ns)),
        "task_index": np.repeat([tasks.index(_task(s)) for s in ordered], lengths).astype(np.int64),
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


def _stats(columns: Mapping[str, npt.NDArray[Any]], features: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """LeRobot's statistics of each feature over ``columns``' rows: per-dimension lists, ``count`` as ``[n]``,
    min and max in the feature's own type (LeRobot keeps integer indices' extremes as integers)."""
    out: dict[str, dict[str, Any]] = {}
    for name in features:
        raw = np.asarray(columns[name]).reshape(len(columns[name]), -1)
        if not len(raw):
            continue
        values = raw.astype(np.float64)
        stat = {"min": raw.min(0), "max": raw.max(0), "mean": values.mean(0), "std": values.std(0)}  # ints stay ints
        stat |= {f"q{round(q * 100):02d}": np.quantile(values, q, axis=0) for q in QUANTILES}
        out[name] = {k: v.tolist() for k, v in stat.items()} | {"count": [len(values)]}
    return out


def _episodes(ordered: Sequence[Mapping[str, Any]], columns: Mapping[str, npt.NDArray[Any]],
              features: Mapping[str, Any], tasks: list[str]) -> dict[str, list[Any]]:
    """The episode table: LeRobot's columns (where each episode's frames are, its tasks and statistics) plus
    the session keys it came from."""
    table: dict[str, list[Any]] = {}
    lo = 0
    for i, s in enumerate(ordered):
        hi = lo + int(s["rows"])
        row: dict[str, Any] = {
            "episode_index": i, "tasks": [tasks[int(columns["task_index"][lo])]], "length": hi - lo,
            "data/chunk_index": 0, "data/file_index": 0, "dataset_from_index": lo, "dataset_to_index": hi,
            "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
            **{k: str(s.get(k) if s.get(k) is not None else "") for k in ("session", "split", "course", "track")},
        }
        for name, stat in _stats({k: v[lo:hi] for k, v in columns.items()}, features).items():
            row |= {f"stats/{name}/{k}": v for k, v in stat.items()}
        for k, v in row.items():
            table.setdefault(k, []).append(v)
        lo = hi
    return table


def _splits(ordered: Sequence[Mapping[str, Any]]) -> dict[str, str]:
    out: dict[str, str] = {}
    for i, s in enumerate(ordered):
        lo = int(out[str(s["split"])].split(":")[0]) if str(s["split"]) in out else i
        out[str(s["split"])] = f"{lo}:{i + 1}"
    return out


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
