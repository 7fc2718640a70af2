"""``build_dataset`` / ``load_dataset`` on hand-built sessions: filters, weights, splits, metadata, errors."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow.parquet as pq
import pytest

from ladpipe.cli import main
from ladpipe.dataset import build_dataset, load_dataset
from ladpipe.errors import DataError, FormatError, LadpipeError, UsageError, VerificationError
from ladpipe.protocol import load_protocol
from ladpipe.sync import sync_all
from tests.helpers.ingested import T0_NS, SessionSpec, write_session

PROTOCOL = load_protocol("generalisation-2019")


def _bad_every_4th_second(t: np.ndarray) -> np.ndarray:
    return ((t - T0_NS) // 1_000_000_000) % 4 == 0


def _synced(root: Path, *extra: SessionSpec) -> Path:
    specs = [
        SessionSpec(name="practice", course="A", role="practice", seconds=6.0),
        SessionSpec(name="train-A", course="A", seconds=12.0, sim={"noise_std": 0.1}),
        SessionSpec(
            name="train-B", course="B", seconds=12.0, gaze_bad=_bad_every_4th_second, sim={"noise_std": 0.1}
        ),
        SessionSpec(
            name="test-C",
            course="C",
            role="test",
            track="1",
            seconds=8.0,
            sim={"noise_std": 0.2},
            help_on=lambda t: np.zeros(t.shape, bool),
        ),
        *extra,
    ]
    for spec in specs:
        write_session(root / "ing", spec)
    sync_all(root / "ing", root / "synced", PROTOCOL)
    return root / "synced"


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("ds")
    synced = _synced(root)
    return build_dataset(synced, root / "dataset", PROTOCOL, help_weight=2.5)


def test_load_gives_protocol_ordered_features(built: Path) -> None:
    ds = load_dataset(built)
    assert ds.X.shape[1] == 363 and ds.n_scan == 360
    assert ds.feature_names[:2] == ("scan_000", "scan_001")
    assert ds.feature_names[360:] == ("gaze_yaw", "user_lin", "user_ang")
    assert ds.target_names == ("assist_ang",)
    data = pl.read_parquet(built / "data.parquet")
    np.testing.assert_array_equal(ds.X[:, 361], data["user_lin"].to_numpy())
    np.testing.assert_array_equal(ds.X[:, :360], np.stack(data["scan"].to_numpy()).astype(np.float64))
    np.testing.assert_array_equal(ds.y, data["assist_ang"].to_numpy())


def test_practice_excluded_and_split_by_course(built: Path) -> None:
    ds = load_dataset(built)
    assert "practice" not in set(ds.session)
    assert set(ds.course[ds.train_mask]) == {"A", "B"}
    assert set(ds.course[ds.test_mask]) == {"C"}
    assert set(ds.track[ds.test_mask]) == {"1"}
    assert ds.fold is not None and set(ds.fold) == {0, 1, 2}


def test_gaze_failures_dropped_and_counted(built: Path) -> None:
    ds = load_dataset(built)
    assert np.all(np.isfinite(ds.X[:, 360]))
    quality = json.loads((built / "quality.json").read_text())
    b = quality["sessions"]["train-B"]
    synced_b = pl.read_parquet(built.parent / "synced" / "train-B.parquet")
    sample = synced_b["t_ns"].to_numpy() - synced_b["age_gaze_ns"].to_numpy() - 2_000_000
    expected = int(_bad_every_4th_second(sample).sum())
    assert b["dropped"] == {"gaze_invalid": expected}
    assert b["rows"] == synced_b.height - expected
    assert b["gaze_failure_share"] == pytest.approx(expected / synced_b.height)
    assert quality["sessions"]["train-A"]["dropped"] == {}
    assert quality["sessions"]["practice"]["split"] is None
    assert int((ds.session == "train-B").sum()) == b["rows"]


def test_help_weights_and_help_share(built: Path) -> None:
    ds = load_dataset(built)
    np.testing.assert_array_equal(ds.weight, np.where(ds.help, 2.5, 1.0))
    quality = json.loads((built / "quality.json").read_text())
    a = ds.session == "train-A"
    assert quality["sessions"]["train-A"]["help_share"] == pytest.approx(ds.help[a].mean())
    assert 0.2 < ds.help[a].mean() < 0.5  # the fixture presses help one second pair in three
    assert quality["sessions"]["test-C"]["help_share"] == 0.0


def test_stats_cover_the_train_split_only(built: Path) -> None:
    ds = load_dataset(built)
    stats = json.loads((built / "stats.json").read_text())
    train = ds.X[ds.train_mask]
    assert stats["count"] == train.shape[0]
    assert stats["features"]["user_ang"]["mean"] == pytest.approx(train[:, 362].mean())
    assert stats["features"]["user_ang"]["mean"] != pytest.approx(ds.X[:, 362].mean())
    np.testing.assert_allclose(stats["features"]["scan"]["max"], train[:, :360].max(axis=0))
    assert stats["target"]["assist_ang"]["std"] == pytest.approx(ds.y[ds.train_mask].std())


def test_info_and_sessions_table(built: Path) -> None:
    info = json.loads((built / "info.json").read_text())
    assert info["format_version"] == 1 and info["rate_hz"] == 4.0
    assert [f["name"] for f in info["features"]] == ["scan", "gaze_yaw", "user_lin", "user_ang"]
    assert info["features"][0]["shape"] == [360]
    assert info["noise_floor"]["rmse_train"] == pytest.approx(0.1)
    assert info["noise_floor"]["rmse_test"] == pytest.approx(0.2)
    sessions = json.loads((built / "sessions.json").read_text())["sessions"]
    ds = load_dataset(built)
    for s in sessions:
        assert set(ds.session[s["from_row"] : s["to_row"]]) == {s["session"]}
        assert s["course"] == ds.course[s["from_row"]]
    assert sessions[-1]["to_row"] == ds.X.shape[0]


def test_same_inputs_same_bytes(built: Path, tmp_path: Path) -> None:
    again = build_dataset(built.parent / "synced", tmp_path / "d2", PROTOCOL, help_weight=2.5)
    for name in ("data.parquet", "info.json", "stats.json", "sessions.json", "quality.json"):
        assert (again / name).read_bytes() == (built / name).read_bytes()


def test_every_course_fold_is_recorded(built: Path, tmp_path: Path) -> None:
    out = build_dataset(built.parent / "synced", tmp_path / "loco", PROTOCOL, help_weight=1.0)
    ds = load_dataset(out)
    folds = {int(k): v for k, v in ds.info["split"]["folds"].items()}
    assert ds.fold is not None
    for f, course in folds.items():
        assert set(ds.course[ds.fold == f]) == {course}


def test_load_refuses_other_format_versions_and_tampering(built: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy"
    shutil.copytree(built, copy)
    info = json.loads((copy / "info.json").read_text())
    info["format_version"] = 99
    (copy / "info.json").write_text(json.dumps(info))
    with pytest.raises(FormatError, match="format version 99"):
        load_dataset(copy)
    shutil.copy(built / "info.json", copy / "info.json")
    (copy / "data.parquet").write_bytes((built / "data.parquet").read_bytes() + b"x")
    with pytest.raises(VerificationError, match="hash"):
        load_dataset(copy)


def _expect_error_keeps_output(tmp_path: Path, synced: Path, err: type[LadpipeError], match: str) -> None:
    out = tmp_path / "dataset"
    build_dataset(_synced(tmp_path / "ok"), out, PROTOCOL, help_weight=2.0)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(err, match=match):
        build_dataset(synced, out, PROTOCOL, help_weight=2.0)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_all_gaze_failed_is_an_error(tmp_path: Path) -> None:
    synced = _synced(
        tmp_path / "bad",
        SessionSpec(name="train-Z", course="B", seconds=4.0, gaze_bad=lambda t: np.ones(t.shape, bool)),
    )
    _expect_error_keeps_output(tmp_path, synced, DataError, "train-Z.*every gaze estimate failed")


def test_no_help_ever_requested_is_an_error(tmp_path: Path) -> None:
    never = lambda t: np.zeros(t.shape, bool)  # noqa: E731
    for spec in (
        SessionSpec(name="a", course="A", seconds=4.0, help_on=never),
        SessionSpec(name="c", course="C", role="test", seconds=4.0, help_on=never),
    ):
        write_session(tmp_path / "nohelp" / "ing", spec)
    sync_all(tmp_path / "nohelp" / "ing", tmp_path / "nohelp" / "synced", PROTOCOL)
    _expect_error_keeps_output(tmp_path, tmp_path / "nohelp" / "synced", DataError, "never requested help")


def test_empty_session_is_an_error(tmp_path: Path) -> None:
    synced = _synced(tmp_path / "empty")
    df = pl.read_parquet(synced / "train-A.parquet")
    table = pq.read_table(synced / "train-A.parquet")
    pq.write_table(table.slice(0, 0), synced / "train-A.parquet")
    assert df.height > 0
    _expect_error_keeps_output(tmp_path, synced, DataError, "train-A.*empty")


def test_missing_stream_names_protocol_and_session(tmp_path: Path) -> None:
    synced = _synced(tmp_path / "miss")
    df = pl.read_parquet(synced / "train-B.parquet").drop("user_ang")
    df.write_parquet(synced / "train-B.parquet")
    _expect_error_keeps_output(tmp_path, synced, DataError, "generalisation-2019.*user_ang.*train-B")


def test_bad_arguments(built: Path, tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="positive"):
        build_dataset(built.parent / "synced", tmp_path / "x", PROTOCOL, help_weight=-1.0)
    with pytest.raises(DataError, match="no synced sessions"):
        build_dataset(tmp_path / "nothing", tmp_path / "x", PROTOCOL, help_weight=1.0)


def test_cli_protocol_that_does_not_parse(
    built: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(SystemExit) as exit_info:
        main(
            [
                "dataset",
                "--synced",
                str(built.parent / "synced"),
                "--out",
                str(tmp_path / "x"),
                "--protocol",
                str(bad),
            ]
        )
    assert exit_info.value.code == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "bad.yaml" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_missing_tick_share_per_stream_is_summarised(tmp_path: Path) -> None:
    gap = SessionSpec(
        name="train-A2", course="A", seconds=9.0, gaze_drop=lambda t: ((t - T0_NS) // 1_000_000_000) % 3 == 1
    )
    synced = _synced(tmp_path, gap)
    built = build_dataset(synced, tmp_path / "dataset", PROTOCOL, help_weight=2.5)
    quality = json.loads((built / "quality.json").read_text())
    kept = [name for name, q in quality["sessions"].items() if q["split"] is not None]
    assert "practice" not in kept and "train-A2" in kept
    missing: dict[str, float] = {}
    ticks = 0
    for name in kept:
        frame = pl.read_parquet(synced / f"{name}.parquet")
        ticks += frame.height
        for col in frame.columns:
            if col.startswith("age_") and col.endswith("_ns"):
                role = col[len("age_") : -len("_ns")]
                share = frame[col].null_count() / frame.height
                assert quality["sessions"][name]["missing_tick_share"][role] == pytest.approx(share, abs=1e-6)
                missing[role] = missing.get(role, 0.0) + share * frame.height
    totals = quality["totals"]["missing_tick_share"]
    assert set(totals) == set(missing)
    for role, m in missing.items():
        assert totals[role] == pytest.approx(m / ticks, abs=1e-6)
    assert totals["gaze"] > 0 and quality["sessions"]["train-A"]["missing_tick_share"]["gaze"] == 0.0
