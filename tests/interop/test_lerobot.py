"""``ladpipe export lerobot``: the LeRobot v3.0 layout, frames equal to the ladpipe dataset's, sessions split at
their gaps so that ``timestamp == frame_index / fps`` within every episode (LeRobot's ``delta_timestamps`` look
frames up by position), LeRobot's statistics over the train split, the course split as episode ranges, the
sampling delays and maximum ages in ``info.json``; and, where lerobot is installed, lerobot's own
``LeRobotDataset`` loads it and answers temporal queries with the right frames."""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from ladpipe.cli import main
from ladpipe.dataset import build_dataset, load_dataset
from ladpipe.interop import export_lerobot
from ladpipe.io import MARKER
from ladpipe.protocol import PIPELINES_DIR, load_protocol
from ladpipe.sync import sync_all
from ladpipe.sync.plan import compile_plan
from tests.helpers.ingested import T0_NS, SessionSpec, write_session

#: The 2019 protocol with its reaction delay fixed (250 ms: one grid period), so the export has a delay to record.
DELAY_MS = 250.0
SESSIONS = ("train-A", "train-B", "test-C")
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
    doc = yaml.safe_load((PIPELINES_DIR / "generalisation-2019.yaml").read_text(encoding="utf-8"))
    doc["alignment"] = {"delay_ms": DELAY_MS}
    (root / "protocol.yaml").write_text(yaml.safe_dump(doc), encoding="utf-8")
    protocol = load_protocol(root / "protocol.yaml")
    specs = [
        SessionSpec(name="train-A", course="A", seconds=10.0),
        SessionSpec(name="train-B", course="B", seconds=10.0,
                    gaze_bad=lambda t: ((t - T0_NS) // 1_000_000_000) % 4 == 0),
        SessionSpec(name="test-C", course="C", role="test", track="1", seconds=8.0),
    ]
    for spec in specs:
        write_session(root / "ing", spec)
    sync_all(root / "ing", root / "synced", protocol)
    return build_dataset(root / "synced", root / "dataset", protocol, help_weight=2.0)


@pytest.fixture(scope="module")
def exported(dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return export_lerobot(dataset, tmp_path_factory.mktemp("out") / "lerobot").root


def _columns(path: Path) -> dict[str, Any]:
    return pq.read_table(path).to_pydict()


def _runs(t_ns: np.ndarray[Any, np.dtype[np.int64]], period_ns: int) -> list[tuple[int, int]]:
    """Where a session's rows break into runs of consecutive grid ticks: ``(start, stop)`` row ranges."""
    cuts = [0, *(np.flatnonzero(np.diff(t_ns) != period_ns) + 1).tolist(), len(t_ns)]
    return list(itertools.pairwise(cuts))


def _session_order(ds: Any) -> np.ndarray[Any, np.dtype[np.intp]]:
    return np.concatenate([np.flatnonzero(ds.session == s) for s in SESSIONS])


def test_layout_and_info(dataset: Path, exported: Path) -> None:
    files = sorted(str(p.relative_to(exported)) for p in exported.rglob("*") if p.is_file())
    assert files == sorted([MARKER, *LEROBOT_PATHS.values()])  # LeRobot's files and ladpipe's output marker
    info = json.loads((exported / LEROBOT_PATHS["info"]).read_text())
    ds = load_dataset(dataset)
    runs = {name: _runs(ds.t_ns[ds.session == name], 250_000_000) for name in SESSIONS}
    assert [len(runs[n]) for n in SESSIONS] == [1, 3, 1]  # train-B's gaze failures drop two stretches of ticks
    assert info["codebase_version"] == "v3.0"
    assert info["fps"] == 4
    assert info["total_episodes"] == 5 and info["total_frames"] == len(ds.X) and info["total_tasks"] == 3
    assert info["splits"] == {"train": "0:4", "test": "4:5"}
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] is None
    features = info["features"]
    assert {k: features[k] for k in LEROBOT_DEFAULT_FEATURES} == LEROBOT_DEFAULT_FEATURES
    assert features["observation.state"] == {"dtype": "float32", "shape": [len(ds.feature_names)],
                                             "names": list(ds.feature_names)}
    assert features["action"] == {"dtype": "float32", "shape": [1], "names": ["assist_ang"]}
    assert info["ladpipe"]["dataset_hash"] == ds.info["dataset_hash"]
    assert info["ladpipe"]["sessions"] == 3


def test_sampling_delay_and_max_ages_are_recorded(dataset: Path, exported: Path) -> None:
    """What a LeRobot user needs to know about how each frame was sampled: the reaction delay between features
    and target (per session), and each stream's maximum age and whether it is delayed."""
    ds = load_dataset(dataset)
    meta = json.loads((exported / LEROBOT_PATHS["info"]).read_text())["ladpipe"]
    assert meta["alignment"]["mode"] == "fixed" and meta["alignment"]["protocol_delay_ms"] == DELAY_MS
    assert meta["alignment"]["delay_ms"] == dict.fromkeys(SESSIONS, DELAY_MS)
    assert meta["alignment"]["delay_ms"] == {s: r["delay_ms"] for s, r in ds.info["alignment"]["sessions"].items()}
    plan = compile_plan(load_protocol("generalisation-2019"))
    assert meta["sampling"]["period_ms"] == 250.0
    assert {role: (v["max_age_ms"], v["when"]) for role, v in meta["sampling"]["streams"].items()} == {
        s.role: (s.max_age_ns / 1e6, s.when) for s in plan.streams}
    assert meta["sampling"]["streams"]["scans"]["max_age_ms"] == 150.0
    assert meta["sampling"]["streams"]["scans"]["when"] == "delayed"
    assert meta["sampling"]["streams"]["assist_cmd"]["when"] == "tick"
    assert meta["filters"] == ds.info["filters"]
    episodes = _columns(exported / LEROBOT_PATHS["episodes"])
    assert episodes["delay_ms"] == [DELAY_MS] * 5


def test_frames_equal_the_dataset(dataset: Path, exported: Path) -> None:
    ds = load_dataset(dataset)
    data = _columns(exported / LEROBOT_PATHS["data"])
    order = _session_order(ds)
    np.testing.assert_array_equal(np.array(data["observation.state"], np.float32), ds.X[order].astype(np.float32))
    np.testing.assert_array_equal(np.array(data["action"], np.float32), ds.y[order].astype(np.float32))
    np.testing.assert_array_equal(data["index"], np.arange(len(order)))
    episodes = _columns(exported / LEROBOT_PATHS["episodes"])
    assert set(episodes) >= LEROBOT_EPISODE_COLUMNS
    assert episodes["session"] == ["train-A", "train-B", "train-B", "train-B", "test-C"]
    assert episodes["segment"] == [0, 0, 1, 2, 0]
    assert episodes["dataset_to_index"][-1] == len(order)
    tasks = pq.read_table(exported / LEROBOT_PATHS["tasks"])
    pandas_meta = json.loads(tasks.schema.metadata[b"pandas"])
    texts = tasks.column(pandas_meta["index_columns"][0]).to_pylist()
    for e, lo in enumerate(episodes["dataset_from_index"]):
        assert texts[data["task_index"][lo]] == episodes["tasks"][e][0]
        assert episodes["tasks"][e][0].endswith(f"course {episodes['course'][e]}")


def test_episodes_are_runs_of_consecutive_ticks(dataset: Path, exported: Path) -> None:
    """Within an episode ``timestamp`` is exactly ``frame_index / fps`` and the frames are consecutive grid ticks;
    the episode table says which session, where in it (offset, first tick's time) and how long the hole before
    it was."""
    ds = load_dataset(dataset)
    data = _columns(exported / LEROBOT_PATHS["data"])
    episodes = _columns(exported / LEROBOT_PATHS["episodes"])
    t_ns = ds.t_ns[_session_order(ds)]
    table = pq.read_table(exported / LEROBOT_PATHS["data"], columns=["timestamp", "frame_index"])
    assert str(table.schema.field("timestamp").type) == "float"  # float32, as LeRobot's DEFAULT_FEATURES
    timestamp, frame = table.column("timestamp").to_numpy(), table.column("frame_index").to_numpy()
    np.testing.assert_array_equal(timestamp, (frame / 4).astype(np.float32))
    for e, (lo, hi) in enumerate(zip(episodes["dataset_from_index"], episodes["dataset_to_index"], strict=True)):
        assert set(data["episode_index"][lo:hi]) == {e}
        assert episodes["length"][e] == hi - lo
        np.testing.assert_array_equal(frame[lo:hi], np.arange(hi - lo))
        np.testing.assert_array_equal(t_ns[lo:hi] - t_ns[lo], frame[lo:hi] * 250_000_000)
        assert episodes["start_t_ns"][e] == t_ns[lo]
        session_t = ds.t_ns[ds.session == episodes["session"][e]]
        assert episodes["session_offset_s"][e] == (t_ns[lo] - session_t[0]) / 1e9
        gap = 0.0 if episodes["segment"][e] == 0 else (t_ns[lo] - t_ns[lo - 1]) / 1e9 - 0.25
        assert episodes["gap_before_s"][e] == gap
    assert episodes["gap_before_s"] == [0.0, 0.0, 1.0, 1.0, 0.0]
    assert sum(episodes["length"]) == len(ds.X)


def _lerobot_rule(index: int, start: int, stop: int, delta_s: float, fps: int) -> tuple[int, bool]:
    """LeRobot 0.4.4's ``delta_timestamps`` lookup (``LeRobotDataset._get_query_indices`` with
    ``get_delta_indices``): the frame at ``index + round(delta * fps)``, clamped into the episode's
    ``[dataset_from_index, dataset_to_index)``, padding where it fell outside."""
    query = index + round(delta_s * fps)
    return max(start, min(stop - 1, query)), not start <= query < stop


@pytest.mark.parametrize("delta_s", [-1.0, -0.5, -0.25, 0.25, 1.0])
def test_delta_timestamps_return_the_requested_tick(dataset: Path, exported: Path, delta_s: float) -> None:
    """LeRobot's positional lookup, run over the export: every unpadded answer is the dataset row of the same
    session at exactly the requested time, and a query into a dropped stretch is padded. Before sessions were
    split, a query across train-B's gaps read a frame a whole second off and did not say so."""
    ds = load_dataset(dataset)
    data = _columns(exported / LEROBOT_PATHS["data"])
    episodes = _columns(exported / LEROBOT_PATHS["episodes"])
    order = _session_order(ds)
    t_ns, session = ds.t_ns[order], ds.session[order]
    padded_inside = 0
    for i, e in enumerate(data["episode_index"]):
        lo, hi = episodes["dataset_from_index"][e], episodes["dataset_to_index"][e]
        got, pad = _lerobot_rule(i, lo, hi, delta_s, 4)
        want_ns = t_ns[i] + round(delta_s * 1e9)
        if not pad:
            assert session[got] == session[i] and t_ns[got] == want_ns
            assert data["timestamp"][got] == data["timestamp"][i] + delta_s
            np.testing.assert_array_equal(data["observation.state"][got], ds.X[order[got]].astype(np.float32))
        else:
            session_t = t_ns[session == session[i]]
            assert not (t_ns[lo] <= want_ns <= t_ns[hi - 1])
            padded_inside += bool(session_t[0] <= want_ns <= session_t[-1])
    assert padded_inside > 0  # some queries did land in train-B's dropped stretches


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
    assert stats["episode_index"]["max"] == [3]  # no test episode
    info = json.loads((exported / LEROBOT_PATHS["info"]).read_text())
    assert "count-weighted mean of the episodes' quantiles" in info["ladpipe"]["stats"]


def test_stats_aggregate_the_episodes_as_lerobot_does(exported: Path) -> None:
    """``meta/stats.json``'s quantiles are the count-weighted mean of the train episodes' own (their values in
    ``meta/episodes``), as LeRobot's ``aggregate_stats`` folds them; timestamp statistics are over
    ``frame_index / fps``."""
    stats = json.loads((exported / LEROBOT_PATHS["stats"]).read_text())
    episodes = _columns(exported / LEROBOT_PATHS["episodes"])
    train = [i for i, split in enumerate(episodes["split"]) if split == "train"]
    counts = np.array([episodes["stats/action/count"][i][0] for i in train], np.float64)
    for key in ("q01", "q50", "q99"):
        per_episode = np.array([episodes[f"stats/action/{key}"][i] for i in train], np.float64)
        np.testing.assert_allclose(stats["action"][key], (per_episode * counts[:, None]).sum(0) / counts.sum(),
                                   rtol=1e-12)
    assert stats["timestamp"]["max"] == [max(episodes["length"][i] for i in train) / 4 - 0.25]
    assert [episodes["stats/frame_index/max"][i] for i in train] == [[episodes["length"][i] - 1] for i in train]


def test_same_inputs_same_bytes(dataset: Path, exported: Path, tmp_path: Path) -> None:
    again = export_lerobot(dataset, tmp_path / "again").root
    for rel in LEROBOT_PATHS.values():
        assert (again / rel).read_bytes() == (exported / rel).read_bytes(), rel


def test_cli_and_bad_input(dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "lr"
    with pytest.raises(SystemExit) as exit_info:
        main(["export", "lerobot", str(dataset), str(out)])
    assert exit_info.value.code == 0
    assert "5 episodes from 3 sessions" in capsys.readouterr().out
    before = (out / LEROBOT_PATHS["info"]).read_bytes()
    not_a_dataset = tmp_path / "not-a-dataset"
    not_a_dataset.mkdir()
    for bad in (["export", "lerobot", str(not_a_dataset), str(out)],
                ["export", "lerobot", str(dataset), str(out), "--protocol", "one-shot-2016"]):
        with pytest.raises(SystemExit) as exit_info:
            main(bad)
        assert exit_info.value.code == 1
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and "\n" not in err
    assert "built with protocol 'generalisation-2019'" in err and "--protocol" in err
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
    assert len(loaded) == len(ds.X) and loaded.num_episodes == 5 and loaded.fps == 4
    assert loaded.meta.info["splits"] == {"train": "0:4", "test": "4:5"}
    order = _session_order(ds)
    for i in (0, len(order) // 2, len(order) - 1):
        item = loaded[i]
        np.testing.assert_array_equal(item["observation.state"].numpy(), ds.X[order[i]].astype(np.float32))
        assert float(item["action"].reshape(-1)[0]) == np.float32(ds.y[order[i]])
        assert item["task"].startswith("assist the wheelchair driver on course ")
    train = ds.X[ds.split == "train"]
    np.testing.assert_allclose(loaded.meta.stats["observation.state"]["mean"], train.mean(0), rtol=1e-5, atol=1e-6)
    assert loaded.meta.features["observation.state"]["names"] == list(ds.feature_names)
    assert list(loaded.meta.episodes["session"]) == ["train-A", "train-B", "train-B", "train-B", "test-C"]


def test_lerobot_delta_timestamps_return_the_right_frames(dataset: Path, exported: Path) -> None:
    """lerobot's own temporal queries: for every frame, the states 0.5 s and 0.25 s before and 0.25 s after
    are the dataset's rows of that session at exactly those times, or padded where the episode has none."""
    module = pytest.importorskip("lerobot.datasets.lerobot_dataset", reason="lerobot is not installed (README: "
                                 "LeRobot datasets)")
    deltas = [-0.5, -0.25, 0.0, 0.25]
    loaded = module.LeRobotDataset("ladpipe/export", root=exported,
                                   delta_timestamps={"observation.state": deltas, "timestamp": deltas})
    ds = load_dataset(dataset)
    order = _session_order(ds)
    t_ns, session = ds.t_ns[order], ds.session[order]
    rows = {(str(s), int(t)): ds.X[j].astype(np.float32) for j, s, t in zip(order, session, t_ns, strict=True)}
    span = {str(s): (t_ns[session == s].min(), t_ns[session == s].max()) for s in SESSIONS}
    padded_at_gaps = 0
    for i in range(len(loaded)):
        item = loaded[i]
        state, pad = item["observation.state"].numpy(), item["observation.state_is_pad"].numpy()
        for k, delta in enumerate(deltas):
            want = (str(session[i]), int(t_ns[i]) + round(delta * 1e9))
            if pad[k]:
                assert want not in rows  # train-B's gaps are longer than any delta: padding hides no tick
                padded_at_gaps += bool(span[want[0]][0] <= want[1] <= span[want[0]][1])
                continue
            np.testing.assert_array_equal(state[k], rows[want])
            assert float(item["timestamp"][k]) == float(item["timestamp"][2]) + delta
    assert padded_at_gaps > 0  # the queries the unsplit export answered with a frame a second off
    stats = json.loads((exported / LEROBOT_PATHS["stats"]).read_text())
    compute = pytest.importorskip("lerobot.datasets.compute_stats")
    data = _columns(exported / LEROBOT_PATHS["data"])
    episode = np.array(data["episode_index"])
    features = loaded.meta.features
    folded = None
    for e in range(4):  # the train episodes, as lerobot's writer folds them one by one
        m = episode == e
        buffer = {k: np.array(data[k], np.float32 if features[k]["dtype"] == "float32" else np.int64)[m]
                  for k in features}
        buffer["timestamp"] = np.array([f / 4 for f in range(int(m.sum()))])
        ep = compute.compute_episode_stats(buffer, features)
        folded = ep if folded is None else compute.aggregate_stats([folded, ep])
    assert folded is not None
    for name in ("observation.state", "action", "frame_index"):
        for key in ("min", "max", "count", "q01", "q10", "q50", "q90", "q99"):
            np.testing.assert_allclose(stats[name][key], np.asarray(folded[name][key]).reshape(-1), rtol=1e-9,
                                       err_msg=f"{name} {key}")
