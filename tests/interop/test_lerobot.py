"""``ladpipe export lerobot``: the LeRobot v3.0 layout, frames equal to the ladpipe dataset's, train-only stats,
the course split as episode ranges; and, where lerobot is installed, lerobot's own ``LeRobotDataset`` loads it."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
from ingested_fixture import T0_NS, SessionSpec, write_session

from ladpipe.cli import main
from ladpipe.dataset import build_dataset, load_dataset
from ladpipe.interop import export_lerobot
from ladpipe.io import MARKER
from ladpipe.protocol import load_protocol
from ladpipe.sync import sync_all

PROTOCOL = load_protocol("generalisation-2019")
#: lerobot 0.4.4, src/lerobot/datasets/utils.py: the path templates and the features every frame carries.
LEROBOT_PATHS = {
    "info": "meta/info.json",
    "stats": "meta/stats.json",
    "tasks": "meta/tasks.parquet",
    "episodes": "meta/episodes/chunk-000/file-000.parquet",
    "data": "data/chunk-000/file-000.parquet",
}
LEROBOT_DEFAULT_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
LEROBOT_EPISODE_COLUMNS = {"episode_index", "tasks", "length", "data/chunk_index", "data/file_index",
                           "dataset_from_index", "dataset_to_index", "meta/episodes/chunk_index",
                           "meta/episodes/file_index"}
LEROBOT_STATS = {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two training courses (B with a gaze failure every fourth second, so ticks are dropped) and a test course."""
    root = tmp_path_factory.mktemp("lerobot")
    specs = [
        SessionSpec(name="train-A", course="A", seconds=10.0),
        SessionSpec(name="train-B", course="B", seconds=10.0,
                    gaze_bad=lambda t: ((t - T0_NS) // 1_000_000_000) % 4 == 0),
        SessionSpec(name="test-C", course="C", role="test", track="1", seconds=8.0),
    ]
    for spec in specs:
        write_session(root / "ing", spec)
    sync_all(root / "ing", root / "synced", PROTOCOL)
    return build_dataset(root / "synced", root / "dataset", PROTOCOL, help_weight=2.0)


@pytest.fixture(scope="module")
def exported(dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return export_lerobot(dataset, tmp_path_factory.mktemp("out") / "lerobot").root


def _columns(path: Path) -> dict[str, Any]:
    return pq.read_table(path).to_pydict()


def test_layout_and_info(dataset: Path, exported: Path) -> None:
    files = sorted(str(p.relative_to(exported)) for p in exported.rglob("*") if p.is_file())
    assert files == sorted([MARKER, *LEROBOT_PATHS.values()])  # LeRobot's files and ladpipe's output marker
    info = json.loads((exported / LEROBOT_PATHS["info"]).read_text())
    ds = load_dataset(dataset)
    assert info["codebase_version"] == "v3.0"
    assert info["fps"] == 4
    assert info["total_episodes"] == 3 and info["total_frames"] == len(ds.X) and info["total_tasks"] == 3
    assert info["splits"] == {"train": "0:2", "test": "2:3"}
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] is None
    features = info["features"]
    assert {k: features[k] for k in LEROBOT_DEFAULT_FEATURES} == LEROBOT_DEFAULT_FEATURES
    assert features["observation.state"] == {"dtype": "float32", "shape": [len(ds.feature_names)],
                                             "names": list(ds.feature_names)}
    assert features["action"] == {"dtype": "float32", "shape": [1], "names": ["assist_ang"]}
    assert info["ladpipe"]["dataset_hash"] == ds.info["dataset_hash"]


def test_frames_equal_the_dataset(dataset: Path, exported: Path) -> None:
    ds = load_dataset(dataset)
    data = _columns(exported / LEROBOT_PATHS["data"])
    order = np.concatenate([np.flatnonzero(ds.session == s) for s in ("train-A", "train-B", "test-C")])
    np.testing.assert_array_equal(np.array(data["observation.state"], np.float32), ds.X[order].astype(np.float32))
    np.testing.assert_array_equal(np.array(data["action"], np.float32), ds.y[order].astype(np.float32))
    np.testing.assert_array_equal(data["index"], np.arange(len(order)))
    episode = np.array(data["episode_index"])
    for e, name in enumerate(("train-A", "train-B", "test-C")):
        m = episode == e
        assert np.array_equal(np.array(data["frame_index"])[m], np.arange(m.sum()))
        t = ds.t_ns[ds.session == name]
        np.testing.assert_allclose(np.array(data["timestamp"])[m], (t - t[0]) / 1e9, atol=1e-6)
    steps = np.diff(np.array(data["timestamp"])[episode == 1])
    assert set(np.round(steps, 6)) >= {0.25} and steps.max() > 0.25  # dropped gaze ticks: gaps, never a merge
    episodes = _columns(exported / LEROBOT_PATHS["episodes"])
    assert set(episodes) >= LEROBOT_EPISODE_COLUMNS
    assert episodes["session"] == ["train-A", "train-B", "test-C"]
    assert episodes["dataset_to_index"][-1] == len(order)
    assert episodes["length"] == [int((ds.session == s).sum()) for s in episodes["session"]]
    tasks = pq.read_table(exported / LEROBOT_PATHS["tasks"])
    pandas_meta = json.loads(tasks.schema.metadata[b"pandas"])
    texts = tasks.column(pandas_meta["index_columns"][0]).to_pylist()
    assert [texts[i] for i in sorted(set(data["task_index"]))] == [e[0] for e in episodes["tasks"]]


def test_stats_cover_the_train_split_only(dataset: Path, exported: Path) -> None:
    ds = load_dataset(dataset)
    stats = json.loads((exported / LEROBOT_PATHS["stats"]).read_text())
    train = ds.X[ds.split == "train"].astype(np.float32).astype(np.float64)
    state = stats["observation.state"]
    assert set(state) == LEROBOT_STATS
    assert state["count"] == [len(train)]
    np.testing.assert_allclose(state["mean"], train.mean(0), rtol=1e-12)
    np.testing.assert_allclose(state["std"], train.std(0), rtol=1e-12, atol=1e-15)
    assert state["max"] == train.max(0).tolist()
    assert stats["episode_index"]["max"] == [1]  # no test episode


def test_same_inputs_same_bytes(dataset: Path, exported: Path, tmp_path: Path) -> None:
    again = export_lerobot(dataset, tmp_path / "again").root
    for rel in LEROBOT_PATHS.values():
        assert (again / rel).read_bytes() == (exported / rel).read_bytes(), rel


def test_cli_and_bad_input(dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "lr"
    with pytest.raises(SystemExit) as exit_info:
        main(["export", "lerobot", str(dataset), str(out)])
    assert exit_info.value.code == 0
    assert "3 episodes" in capsys.readouterr().out
    before = (out / LEROBOT_PATHS["info"]).read_bytes()
    with pytest.raises(SystemExit) as exit_info:
        main(["export", "lerobot", str((tmp_path / "not-a-dataset").mkdir() or tmp_path / "not-a-dataset"), str(out)])
    assert exit_info.value.code == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "not-a-dataset" in err
    assert (out / LEROBOT_PATHS["info"]).read_bytes() == before  # the good export is kept


def test_lerobot_dataset_loads_the_export(dataset: Path, exported: Path) -> None:
    module = pytest.importorskip(
        "lerobot.datasets.lerobot_dataset",
        reason="lerobot is not installed: it pins torch < 2.11 (0.4.4, the last release for Python 3.11), so it "
               "cannot share ladpipe[pipeline]'s torch 2.13.0; install ladpipe[lerobot] in its own environment "
               "(README: LeRobot)",
    )
    ds = load_dataset(dataset)
    loaded = module.LeRobotDataset("ladpipe/export", root=exported)
    assert loaded.meta.info["codebase_version"] == module.CODEBASE_VERSION
    assert len(loaded) == len(ds.X) and loaded.num_episodes == 3 and loaded.fps == 4
    assert loaded.meta.info["splits"] == {"train": "0:2", "test": "2:3"}
    order = np.concatenate([np.flatnonzero(ds.session == s) for s in ("train-A", "train-B", "test-C")])
    for i in (0, len(order) // 2, len(order) - 1):
        item = loaded[i]
        np.testing.assert_array_equal(item["observation.state"].numpy(), ds.X[order[i]].astype(np.float32))
        assert float(item["action"].reshape(-1)[0]) == np.float32(ds.y[order[i]])
        assert item["task"].startswith("assist the wheelchair driver on course ")
    train = ds.X[ds.split == "train"]
    np.testing.assert_allclose(loaded.meta.stats["observation.state"]["mean"], train.mean(0), rtol=1e-5, atol=1e-6)
    assert loaded.meta.features["observation.state"]["names"] == list(ds.feature_names)
    assert loaded.meta.episodes["session"] == ["train-A", "train-B", "test-C"]
