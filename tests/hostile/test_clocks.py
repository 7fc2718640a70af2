"""Clocks that go wrong mid-session: each fails the session with one line naming the topic, or, with
``--allow-clock-faults``, drops exactly the messages the fault spoils, counts them in ``<session>.sync.json``
and the dataset's quality report, and leaves every kept target what the clean session gives.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml

from ladpipe.cli import main
from ladpipe.dataset import build_dataset
from ladpipe.protocol import PIPELINES_DIR, load_protocol
from ladpipe.sync import sync_all
from tests.helpers.ingested import T0_NS, SessionSpec, key, write_session

S = 1_000_000_000


def _protocol(tmp_path: Path, **changes: Any) -> Path:
    doc = yaml.safe_load((PIPELINES_DIR / "generalisation-2019.yaml").read_text())
    doc.update({"alignment": {"delay_ms": 0}, **changes})
    path = tmp_path / "lab.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _edit(folder: Path, topic: str, column: str, change: Any) -> int:
    """Apply ``change`` (numpy in, numpy out) to one column of an ingested topic, rows kept in log-time order;
    the number of rows whose value changed."""
    path = folder / f"{key(topic)}.parquet"
    table = pq.read_table(path)
    old = table.column(column).to_numpy()
    new = change(old.copy())
    table = table.set_column(table.schema.get_field_index(column), column, pa.array(new, pa.int64()))
    order = np.argsort(table.column("log_time_ns").to_numpy(), kind="stable")
    pq.write_table(table.take(pa.array(order)), path)
    return int(np.count_nonzero(old != new))


def _sync(argv: list[str], capsys: pytest.CaptureFixture[str], tally: Counter[str], code: int) -> str:
    tally["cases tried"] += 1
    with pytest.raises(SystemExit) as exc:
        main(["sync", *argv])
    err = capsys.readouterr().err.strip()
    tally["tracebacks"] += "Traceback" in err
    assert exc.value.code == code, err
    if code:
        assert err.startswith("error: ") and len(err.splitlines()) == 1, err
        tally["clean errors"] += 1
    return err


def _sessions(root: Path, **train: Any) -> Path:
    write_session(root / "ing", SessionSpec(name="train-A", course="A", seconds=20.0, **train))
    write_session(root / "ing", SessionSpec(name="test-C", course="C", role="test", track="1", seconds=6.0))
    return root / "ing" / "train-A"


def test_demonstrator_stamps_jumping_back_fail_the_session_or_drop_just_them(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    """Issue 28: on header_stamp, the demonstrator's stamps stepping back 30 s mid-session gave wrong targets
    silently (sync exited 0, sync.json recorded 750,064 ppm of drift and a 7.5 s residual)."""
    protocol = _protocol(tmp_path, clock="header_stamp")
    clean = tmp_path / "clean"
    _sessions(clean, remote_offset_ns=S // 5, remote_drift=50e-6)
    sync_all(clean / "ing", clean / "synced", load_protocol(protocol))
    folder = _sessions(tmp_path, remote_offset_ns=S // 5, remote_drift=50e-6)
    jumped = _edit(folder, "/assist/cmd_vel", "stamp_ns", lambda st: np.where(st > T0_NS + 12 * S, st - 30 * S, st))
    out = tmp_path / "synced"
    argv = ["--ingested", str(tmp_path / "ing"), "--out", str(out), "--protocol", str(protocol)]
    err = _sync(argv, capsys, tally, 1)
    assert "session 'train-A': clock fault: /assist/cmd_vel: " in err and "jump off the log clock" in err, err
    assert "--allow-clock-faults" in err and not out.exists()

    _sync([*argv, "--allow-clock-faults"], capsys, tally, 0)
    diag = json.loads((out / "train-A.sync.json").read_text())
    assert diag["clock_dropped"] == {"/assist/cmd_vel": jumped}
    assert len(diag["clock_faults"]) == 1 and "/assist/cmd_vel" in diag["clock_faults"][0]
    fit = diag["clock_offsets"]["/assist/cmd_vel"]
    assert abs(fit["clock_drift_ppm"] - 50) < 5 and fit["residual_std_ns"] < 1_000_000  # fitted on the good part
    got = pl.read_parquet(out / "train-A.parquet").select("t_ns", "assist_ang")
    want = pl.read_parquet(clean / "synced" / "train-A.parquet").select("t_ns", pl.col("assist_ang").alias("want"))
    both = got.join(want, on="t_ns").drop_nulls("assist_ang")
    assert both["want"].null_count() == 0
    assert both.height > 40 and (both["assist_ang"] == both["want"]).all()  # every kept target is the right one
    assert diag["grid"]["end_ns"] <= T0_NS + 12 * S + S // 10  # the grid ends where the good stamps do

    dataset = build_dataset(out, tmp_path / "dataset", load_protocol(protocol))
    quality = json.loads((dataset / "quality.json").read_text())["sessions"]["train-A"]["sync"]
    assert quality["clock_dropped"] == {"/assist/cmd_vel": jumped} and quality["clock_faults"]


def test_recorder_clock_stepping_back_fails_the_session(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    """Issue 28: on log_time, the recorder's clock stepped back 5 s put 119 of 218 ticks on the wrong
    messages with ``out_of_order_log: 0`` (ingest stores rows in log-time order)."""
    protocol = _protocol(tmp_path)
    clean = tmp_path / "clean"
    _sessions(clean)
    sync_all(clean / "ing", clean / "synced", load_protocol(protocol))
    folder = _sessions(tmp_path)
    for name in json.loads((folder / "ingest.json").read_text())["topics"]:
        if name != "/tf_static":
            _edit(folder, name, "log_time_ns", lambda t: np.where(t > T0_NS + 8 * S, t - 5 * S, t))
    out = tmp_path / "synced"
    argv = ["--ingested", str(tmp_path / "ing"), "--out", str(out), "--protocol", str(protocol)]
    err = _sync(argv, capsys, tally, 1)
    assert "clock fault" in err and "/scan_front_left: " in err and "jump off the log clock" in err, err

    # allowed: the doubtful window (where the log clock ran twice) goes from every stream, stamped or not; what
    # is left runs on the stepped clock throughout, so each tick holds the clean session's values 5 s later
    _sync([*argv, "--allow-clock-faults"], capsys, tally, 0)
    diag = json.loads((out / "train-A.sync.json").read_text())
    assert set(diag["clock_dropped"]) >= {"/user/cmd_vel", "/scan_front_left", "/help_button"}
    got = pl.read_parquet(out / "train-A.parquet").select("t_ns", "user_ang", "assist_ang")
    want = pl.read_parquet(clean / "synced" / "train-A.parquet").select(
        (pl.col("t_ns") - 5 * S).alias("t_ns"), pl.col("user_ang").alias("u"), pl.col("assist_ang").alias("a"))
    assert got["t_ns"].min() > T0_NS + 8 * S and got.height > 10
    both = got.join(want, on="t_ns", how="left")
    assert both.select(pl.all().null_count()).sum_horizontal().item() == 0  # every tick has both values
    assert (both["user_ang"] == both["u"]).all() and (both["assist_ang"] == both["a"]).all()


def test_a_log_time_far_past_the_recording_fails_the_session_or_is_dropped(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    """Issue 28: one row at 2**63 - 1 stretched the session's span to centuries."""
    folder = _sessions(tmp_path)
    _edit(folder, "/user/cmd_vel", "log_time_ns", lambda t: np.concatenate([t[:-1], [2**63 - 1]]))
    argv = ["--ingested", str(tmp_path / "ing"), "--out", str(tmp_path / "synced"),
            "--protocol", str(_protocol(tmp_path))]
    err = _sync(argv, capsys, tally, 1)
    assert "/user/cmd_vel: 1 log time(s) apart from the recording" in err, err
    _sync([*argv, "--allow-clock-faults"], capsys, tally, 0)
    diag = json.loads((tmp_path / "synced" / "train-A.sync.json").read_text())
    assert diag["clock_dropped"] == {"/user/cmd_vel": 1}
    assert diag["grid"]["end_ns"] < T0_NS + 21 * S


def test_a_remote_clock_drifting_past_the_limit_fails_the_session(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    _sessions(tmp_path, remote_drift=0.01)
    err = _sync(["--ingested", str(tmp_path / "ing"), "--out", str(tmp_path / "synced"),
                 "--protocol", str(_protocol(tmp_path, clock="header_stamp"))], capsys, tally, 1)
    assert "/assist/cmd_vel: its header stamps fit the log clock with drift 10000 ppm (limit 1000)" in err, err


def test_clean_clocks_sync_with_nothing_dropped(tmp_path: Path) -> None:
    _sessions(tmp_path, remote_offset_ns=-S // 4, remote_drift=-80e-6)
    protocol = load_protocol(_protocol(tmp_path, clock="header_stamp"))
    [path, _] = sync_all(tmp_path / "ing", tmp_path / "synced", protocol)
    diag = json.loads(path.with_suffix(".sync.json").read_text())
    assert diag["clock_faults"] == [] and diag["clock_dropped"] == {}


def test_a_sparse_stream_stays_inside_the_recording(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    """The recording's span is that of all its streams together: a topic that speaks twice, far apart (a button
    pressed twice), is no fault; a message apart from every stream is."""
    import ladpipe.sync.clock

    monkeypatch.setattr(ladpipe.sync.clock, "MAX_SILENCE_NS", 5 * S)  # the 10 minutes, scaled to a 20 s session
    folder = _sessions(tmp_path)
    path = folder / f"{key('/help_button')}.parquet"
    table = pq.read_table(path)
    pq.write_table(table.take(pa.array([10, 170])), path)  # 16 s apart, longer than the silence limit
    argv = ["--ingested", str(tmp_path / "ing"), "--out", str(tmp_path / "synced"),
            "--protocol", str(_protocol(tmp_path))]
    _sync(argv, capsys, tally, 0)
    diag = json.loads((tmp_path / "synced" / "train-A.sync.json").read_text())
    assert diag["clock_faults"] == [] and diag["clock_dropped"] == {}
    _edit(folder, "/help_button", "log_time_ns", lambda t: np.array([t[0], t[-1] + 60 * S]))
    err = _sync(argv, capsys, tally, 1)
    assert "/help_button: 1 log time(s) apart from the recording" in err, err


def test_a_log_clock_step_that_ingest_recorded_fails_the_session_or_drops_its_window(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    """A recorder whose streams carry no header stamps: only ingest, reading in the order the recorder wrote,
    saw its clock step back (``topics.<topic>.log_clock_back``); sync acts on that record."""
    protocol = _protocol(tmp_path)
    folder = _sessions(tmp_path)
    doc = json.loads((folder / "ingest.json").read_text())
    for name, entry in doc["topics"].items():
        if name == "/tf_static":
            continue
        t = pq.read_table(folder / entry["file"]).column("log_time_ns").to_numpy()
        entry["log_clock_back"] = [[int(t[t <= T0_NS + 8 * S].max()), int(t[t > T0_NS + 8 * S].min()) - 5 * S]]
        _edit(folder, name, "log_time_ns", lambda t: np.where(t > T0_NS + 8 * S, t - 5 * S, t))
        _edit(folder, name, "stamp_ns", np.zeros_like)  # no stamps to see it by
    (folder / "ingest.json").write_text(json.dumps(doc))
    out = tmp_path / "synced"
    argv = ["--ingested", str(tmp_path / "ing"), "--out", str(out), "--protocol", str(protocol)]
    err = _sync(argv, capsys, tally, 1)
    assert "/user/cmd_vel: the recorder's log clock went back 1 time(s) (by up to 4.98 s)" in err, err
    _sync([*argv, "--allow-clock-faults"], capsys, tally, 0)
    synced = pl.read_parquet(out / "train-A.parquet")
    inside = synced.filter((pl.col("t_ns") > T0_NS + 3 * S + S // 2) & (pl.col("t_ns") <= T0_NS + 8 * S))
    outside = synced.filter((pl.col("t_ns") < T0_NS + 3 * S) | (pl.col("t_ns") > T0_NS + 8 * S))
    assert inside.height > 10 and outside.height > 20
    for column in ("user_ang", "assist_ang"):  # the window the clock ran twice has no sample of either run
        assert inside[column].null_count() == inside.height and outside[column].null_count() == 0
    diag = json.loads((out / "train-A.sync.json").read_text())
    assert diag["clock_dropped"]["/user/cmd_vel"] > 0 and diag["clock_dropped"]["/help_button"] > 0
