"""``sync_all`` on hand-built ingested sessions: values, ages, grid, scan geometry, clocks, errors,
atomicity."""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml

from ladpipe.errors import DataError, FormatError
from ladpipe.io import MARKER
from ladpipe.protocol import PIPELINES_DIR, Alignment, Protocol, load_protocol
from ladpipe.runtime.features import bin_angles
from ladpipe.sync import sync_all
from tests.helpers.ingested import SCANNERS, T0_NS, SessionSpec, ang_assist, ang_user, box_range, write_session


def _protocol(tmp_path: Path, **changes: object) -> Protocol:
    doc = yaml.safe_load((PIPELINES_DIR / "generalisation-2019.yaml").read_text())
    doc["alignment"] = {"delay_ms": 0}
    doc.update(changes)
    path = tmp_path / f"proto-{len(list(tmp_path.glob('proto-*.yaml')))}.yaml"
    path.write_text(yaml.safe_dump(doc))
    return load_protocol(path)


# the hand-built sessions' demonstrator is a function of time, not of the inputs: no delay to estimate
PROTOCOL = replace(load_protocol("generalisation-2019"), alignment=Alignment(delay_ms=0.0))


@pytest.fixture
def synced(tmp_path: Path) -> pl.DataFrame:
    write_session(tmp_path / "ing", SessionSpec(name="s1", seconds=10.0))
    (path,) = sync_all(tmp_path / "ing", tmp_path / "out", PROTOCOL)
    return pl.read_parquet(path)


def test_columns_and_grid(synced: pl.DataFrame) -> None:
    for col in (
        "t_ns",
        "session",
        "course",
        "scan",
        "gaze_yaw",
        "gaze_ok",
        "user_lin",
        "user_ang",
        "assist_lin",
        "assist_ang",
        "help",
        "joint_lin",
        "joint_ang",
        "x",
        "y",
        "yaw",
        "age_scans_ns",
        "age_help_ns",
    ):
        assert col in synced.columns
    t = synced["t_ns"].to_numpy()
    assert np.all(np.diff(t) == 250_000_000)
    # live window starts at the latest first sample: scan_back, stamped +39 ms, received 2 ms later
    first = T0_NS + 41_000_000
    assert t[0] == -(-first // 250_000_000) * 250_000_000
    assert synced["scan"].dtype == pl.Array(pl.Float32, 360)
    assert synced["session"].unique().to_list() == ["s1"]


def test_values_are_the_latest_samples_at_or_before(synced: pl.DataFrame) -> None:
    t = synced["t_ns"].to_numpy()
    # the target at the tick: the latest assist command, at most 20 ms old at 50 Hz
    target_age = synced["age_assist_cmd_ns"].to_numpy()
    assert np.all((target_age >= 0) & (target_age < 20_000_000))
    np.testing.assert_allclose(synced["assist_ang"].to_numpy(), ang_assist(t - target_age - 2_000_000))
    # the features as of the target's sample time (delay 0 here): user cmd at 50 Hz, stamped T0 + 2 ms +
    # k*20 ms, received 2 ms later; never a later one
    features_t = synced["features_t_ns"].to_numpy()
    np.testing.assert_array_equal(features_t, t - target_age)
    age = synced["age_user_cmd_ns"].to_numpy()
    assert np.all((age >= 0) & (age < 20_000_000))
    np.testing.assert_allclose(synced["user_ang"].to_numpy(), ang_user(features_t - age - 2_000_000))
    assert synced["user_lin"].unique().to_list() == [0.5]


def test_a_fixed_delay_takes_the_features_that_much_earlier(tmp_path: Path) -> None:
    write_session(tmp_path / "ing", SessionSpec(name="s1", seconds=10.0))
    (path,) = sync_all(tmp_path / "ing", tmp_path / "out", _protocol(tmp_path, alignment={"delay_ms": 270}))
    df = pl.read_parquet(path)
    t, target_age = df["t_ns"].to_numpy(), df["age_assist_cmd_ns"].to_numpy()
    features_t = df["features_t_ns"].to_numpy()
    np.testing.assert_array_equal(features_t, t - target_age - 270_000_000)
    for role in ("user_cmd", "gaze", "scans", "odom", "joint_cmd"):
        age = df[f"age_{role}_ns"].drop_nulls().to_numpy()
        assert np.all(age >= 0), role
    user_t = features_t - df["age_user_cmd_ns"].to_numpy()
    assert np.all(user_t <= t - 270_000_000)
    np.testing.assert_allclose(df["user_ang"].to_numpy(), ang_user(user_t - 2_000_000))
    # the help state is taken at the tick, like the target
    assert np.all(df["age_help_ns"].to_numpy() < 100_000_000)
    diag = json.loads((tmp_path / "out" / "s1.sync.json").read_text())
    assert diag["alignment"]["delay_ms"] == 270.0
    assert diag["alignment"]["source"] == "fixed by the protocol"


def test_help_is_nearest_previous(synced: pl.DataFrame) -> None:
    age = synced["age_help_ns"].to_numpy()
    assert np.all(age >= 0) and np.all(age < 100_000_000)
    sample_stamp = synced["t_ns"].to_numpy() - age - 2_000_000
    expected = ((sample_stamp - T0_NS) // 2_000_000_000) % 3 == 0
    np.testing.assert_array_equal(synced["help"].to_numpy(), expected)


def test_merged_scan_matches_the_room(synced: pl.DataFrame) -> None:
    scan = np.asarray(synced["scan"].to_numpy()[0], dtype=np.float64)
    truth = box_range(0.0, 0.0, bin_angles(360))
    hit = scan > 0
    assert hit.mean() > 0.95
    err = np.abs(1.0 / scan[hit] - truth[hit])
    assert np.median(err) < 0.01
    assert np.percentile(err, 99) < 0.08
    assert synced["min_range"][0] == pytest.approx(float((1.0 / scan[hit]).min()), rel=1e-6)


def test_gaze_failures_are_flagged(tmp_path: Path) -> None:
    bad = lambda t: ((t - T0_NS) // 1_000_000_000) % 2 == 0  # noqa: E731
    write_session(tmp_path / "ing", SessionSpec(seconds=10.0, gaze_bad=bad))
    (path,) = sync_all(tmp_path / "ing", tmp_path / "out", PROTOCOL)
    df = pl.read_parquet(path)
    sample = df["features_t_ns"].to_numpy() - df["age_gaze_ns"].to_numpy() - 2_000_000
    np.testing.assert_array_equal(df["gaze_ok"].to_numpy(), ~bad(sample))
    diag = json.loads((tmp_path / "out" / "s1.sync.json").read_text())
    assert diag["gaze_failure_share"] == pytest.approx(float(bad(sample).mean()), abs=1e-6)


def test_header_stamp_clock_estimates_and_corrects_the_remote_offset(tmp_path: Path) -> None:
    offset, drift = 3_700_000_000, 40e-6
    write_session(tmp_path / "ing", SessionSpec(seconds=30.0, remote_offset_ns=offset, remote_drift=drift))
    (path,) = sync_all(tmp_path / "ing", tmp_path / "out", _protocol(tmp_path, clock="header_stamp"))
    diag = json.loads((tmp_path / "out" / "s1.sync.json").read_text())
    fit = diag["clock_offsets"]["/assist/cmd_vel"]
    assert fit["clock_drift_ppm"] == pytest.approx(drift * 1e6, abs=0.5)
    assert fit["clock_offset_ns"] == pytest.approx(offset - 2_000_000, abs=1_000_000)
    df = pl.read_parquet(path)
    # once corrected, the latest assist sample at each tick is the one the demonstrator sent then
    sample = df["t_ns"].to_numpy() - df["age_assist_cmd_ns"].to_numpy()
    age = df["age_assist_cmd_ns"].to_numpy()
    assert age.min() >= 0 and age.max() <= 22_000_000
    np.testing.assert_allclose(df["assist_ang"].to_numpy(), ang_assist(sample), atol=0.03)


def test_same_inputs_same_bytes(tmp_path: Path) -> None:
    write_session(tmp_path / "ing", SessionSpec(seconds=5.0))
    (a,) = sync_all(tmp_path / "ing", tmp_path / "o1", PROTOCOL)
    (b,) = sync_all(tmp_path / "ing", tmp_path / "o2", PROTOCOL)
    assert a.read_bytes() == b.read_bytes()


def test_missing_stream_names_protocol_and_session_and_keeps_earlier_output(tmp_path: Path) -> None:
    write_session(tmp_path / "ing", SessionSpec(name="good", seconds=5.0))
    sync_all(tmp_path / "ing", tmp_path / "out", PROTOCOL)
    before = (tmp_path / "out" / "good.parquet").read_bytes()
    write_session(tmp_path / "ing", SessionSpec(name="nogaze", seconds=5.0, omit=("/gaze",)))
    with pytest.raises(DataError, match=r"generalisation-2019.*/gaze.*nogaze"):
        sync_all(tmp_path / "ing", tmp_path / "out", PROTOCOL)
    assert (tmp_path / "out" / "good.parquet").read_bytes() == before
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted([MARKER, "good.parquet", "good.sync.json"])


def test_empty_topic_and_no_overlap_are_clear_errors(tmp_path: Path) -> None:
    write_session(
        tmp_path / "ing", SessionSpec(name="e", seconds=5.0, gaze_drop=lambda t: np.ones(t.shape, bool))
    )
    with pytest.raises(DataError, match="/gaze has no messages"):
        sync_all(tmp_path / "ing", tmp_path / "out", PROTOCOL)
    shutil.rmtree(tmp_path / "ing")
    with pytest.raises(DataError, match="no ingested sessions"):
        (tmp_path / "ing").mkdir()
        sync_all(tmp_path / "ing", tmp_path / "out", PROTOCOL)


def test_missing_scanner_mount_is_a_clear_error(tmp_path: Path) -> None:
    write_session(tmp_path / "ing", SessionSpec(seconds=5.0))
    proto = _protocol(tmp_path, scan={"beams": 360, "base_frame": "chassis"})
    with pytest.raises(DataError, match=r"no transform from 'chassis' to scanner frame"):
        sync_all(tmp_path / "ing", tmp_path / "out", proto)


def test_scanner_mounts_come_from_tf(tmp_path: Path) -> None:
    """A mount moved in /tf_static moves where the wall shows up: the merge really uses the transforms."""
    write_session(tmp_path / "ing", SessionSpec(seconds=3.0))
    path = tmp_path / "ing" / "s1" / "tf_static.parquet"
    table = pq.read_table(path)
    rows = table.column("transforms").to_pylist()
    for tf in rows[0]:
        tf["transform"]["translation"]["x"] += 0.5  # every scanner half a metre further forward
    i = table.schema.get_field_index("transforms")
    pq.write_table(
        table.set_column(i, "transforms", pa.array(rows, table.schema.field("transforms").type)), path
    )
    (out,) = sync_all(tmp_path / "ing", tmp_path / "out", PROTOCOL)
    scan = np.asarray(pl.read_parquet(out)["scan"].to_numpy()[0], dtype=np.float64)
    ahead = 1.0 / scan[180]
    assert ahead == pytest.approx(box_range(0.0, 0.0, np.array([0.0]))[0] + 0.5, abs=0.05)
    assert len(SCANNERS) == 3 and math.isfinite(ahead)


def test_schema_file_matches_the_written_table(synced: pl.DataFrame) -> None:
    from ladpipe.sync.schema import synced_schema

    doc = json.loads((Path(__file__).resolve().parents[2] / "schemas" / "synced.schema.json").read_text())
    assert [c["name"] for c in doc["columns"]] == synced_schema().names == synced.columns


def _rewrite_scan_rows(path: Path, column: str, from_row: int, change: object) -> None:
    """Rewrite ``column`` of a scanner's table from ``from_row`` on with ``change(value)``."""
    table = pq.read_table(path)
    values = table.column(column).to_pylist()
    values[from_row:] = [change(v) for v in values[from_row:]]  # type: ignore[operator]
    idx = table.schema.get_field_index(column)
    table = table.set_column(idx, table.schema.field(idx), pa.array(values, table.schema.field(idx).type))
    pq.write_table(table, path)


@pytest.mark.parametrize("field", ["angle_min", "angle_increment", "range_max"])
def test_scan_geometry_changing_mid_session_is_a_clear_error(tmp_path: Path, field: str) -> None:
    write_session(tmp_path / "ing", SessionSpec(seconds=3.0))
    _rewrite_scan_rows(tmp_path / "ing" / "s1" / "scan_back.parquet", field, 7, lambda v: v * 1.5)
    with pytest.raises(DataError, match=rf"/scan_back changes its scan geometry mid-session \({field} .* message 7"):
        sync_all(tmp_path / "ing", tmp_path / "out", PROTOCOL)
    assert not (tmp_path / "out").exists()


def test_scan_width_changing_mid_session_is_a_clear_error(tmp_path: Path) -> None:
    write_session(tmp_path / "ing", SessionSpec(seconds=3.0))
    _rewrite_scan_rows(tmp_path / "ing" / "s1" / "scan_back.parquet", "ranges", 7, lambda v: v[:-10])
    with pytest.raises(FormatError, match=r"scans change width"):
        sync_all(tmp_path / "ing", tmp_path / "out", PROTOCOL)


def test_shuffled_topic_rows_give_the_same_bytes(tmp_path: Path) -> None:
    """Rows out of log order (so no proven order: the resampler's own pass runs) change nothing."""
    write_session(tmp_path / "ing", SessionSpec(seconds=4.0))
    (first,) = sync_all(tmp_path / "ing", tmp_path / "a", PROTOCOL)
    rng = np.random.default_rng(3)
    for name in ("user__cmd_vel.parquet", "help_button.parquet", "scan_back.parquet"):
        path = tmp_path / "ing" / "s1" / name
        table = pq.read_table(path)
        pq.write_table(table.take(pa.array(rng.permutation(table.num_rows))), path)
    (second,) = sync_all(tmp_path / "ing", tmp_path / "b", PROTOCOL)
    assert first.read_bytes() == second.read_bytes()
    diag = json.loads((tmp_path / "b" / "s1.sync.json").read_text())
    assert diag["topics"]["/user/cmd_vel"]["out_of_order_log"] > 0
