"""The report's pictures on hand-built inputs: gaps stay gaps, the heat map and distributions draw, the
alignment curves are read from info.json only when present, parameters become rows."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ladpipe.report.document import Document, Image
from ladpipe.report.figures import TrackTrace, broken_at_gaps, plot_grid, plot_tracks
from ladpipe.report.inputs import ReportInputs
from ladpipe.report.provenance import _flat_params
from ladpipe.report.timing import (
    alignment_curves,
    alignment_lines,
    delay_paths,
    delivery_latencies_ms,
    sample_ages_ms,
    timing_section,
)

PNG = b"\x89PNG\r\n\x1a\n"


def test_lines_break_at_dropped_ticks() -> None:
    t = np.array([0.0, 0.25, 0.5, 1.5, 1.75])  # ticks 0.75-1.25 dropped
    tt, y = broken_at_gaps(t, np.arange(5.0))
    assert np.array_equal(tt, [0.0, 0.25, 0.5, np.nan, 1.5, 1.75], equal_nan=True)
    assert np.array_equal(y, [0, 1, 2, np.nan, 3, 4], equal_nan=True)
    assert np.array_equal(broken_at_gaps(np.arange(4.0))[0], np.arange(4.0))  # no gap: unchanged


def test_tracks_grid_and_best_equal_to_baseline(tmp_path: Path) -> None:
    t = np.arange(40) * 0.25
    same = np.sin(t)
    trace = TrackTrace("1", t, np.cos(t), {"best: A__M": same, "baseline: A__M": same.copy()})
    assert plot_tracks([trace], tmp_path / "f3.png").read_bytes().startswith(PNG)
    rows = [{"cell": f"{r}__{m}", "reducer": r, "model": m, "test_rmse": 0.1 + i, "test_rmse_ci_low": 0.05 + i,
             "test_rmse_ci_high": 0.2 + i} for i, (r, m) in enumerate([("A", "M"), ("A", "N"), ("B", "M")])]
    rows.append({"cell": "B__N", "reducer": "B", "model": "N", "test_rmse": None})
    png = plot_grid(rows, tmp_path / "t1.png", best="A__M", baseline="B__M", unit="rad/s")
    assert png.read_bytes().startswith(PNG)
    assert png.read_bytes() == plot_grid(rows, tmp_path / "again.png", best="A__M", baseline="B__M",
                                         unit="rad/s").read_bytes()


def test_sample_ages_and_alignment(tmp_path: Path) -> None:
    synced = tmp_path / "synced"
    synced.mkdir()
    pq.write_table(pa.table({"t_ns": [0, 250], "age_gaze_ns": [5_000_000, None], "age_scans_ns": [0, 20_000_000]}),
                   synced / "s1.parquet")
    ages = sample_ages_ms(synced, ["s1", "missing"])
    assert set(ages) == {"gaze", "scans"}
    assert np.array_equal(ages["gaze"], [5.0, np.nan], equal_nan=True) and ages["scans"].tolist() == [0.0, 20.0]
    assert alignment_curves({}) == {}
    info = {"alignment": {"mode": "fixed", "delay_ms": 0.0, "carries_target": ["joint_ang"],
                          "sessions": {"s1": {"delay_ms": 250, "truth_ms": 258.0,
                                              "estimate": {"delay_ms": 251.0, "ci_ms": [200, 300],
                                                           "curve": {"delay_ms": [0, 250, 500],
                                                                     "rmse": [0.9, 0.1, 0.4]}}}}}}
    (delay, score, chosen), = alignment_curves(info).values()
    assert delay.tolist() == [0, 250, 500] and score.tolist() == [0.9, 0.1, 0.4] and chosen == 250.0
    words = " ".join(alignment_lines(info))
    assert "fixed by the protocol" in words and "258 ms" in words and "joint_ang" in words and "Warning" in words
    dataset = tmp_path / "dataset"
    dataset.mkdir()
    (dataset / "sessions.json").write_text(json.dumps({"sessions": [{"session": "s1"}]}))
    ingested = tmp_path / "ingested" / "s1"
    ingested.mkdir(parents=True)
    pq.write_table(pa.table({"log_time_ns": [100_000_000, 200_000_000], "stamp_ns": [60_000_000, 150_000_000]}),
                   ingested / "gaze.parquet")
    (ingested / "ingest.json").write_text(json.dumps({"topics": {"/gaze": {"file": "gaze.parquet"},
                                                                 "/assist": {"file": "assist.parquet"}}}))
    clocks = {"/gaze": {"clock": {"stamped": True, "remote": False}},
              "/assist": {"clock": {"stamped": True, "remote": True}},  # another clock: not a latency
              "/joy": {"clock": {"stamped": False, "remote": False}}}
    (synced / "s1.sync.json").write_text(json.dumps({"topics": clocks}))
    latencies = delivery_latencies_ms(tmp_path / "ingested", synced, ["s1"])
    assert list(latencies) == ["/gaze"] and latencies["/gaze"].tolist() == [40.0, 50.0]
    doc = Document("T")
    timing_section(doc, ReportInputs(synced=synced, dataset=dataset, ingested=tmp_path / "ingested"), info, tmp_path)
    images = [b for b in doc.blocks if isinstance(b, Image)]
    assert [i.path.name for i in images] == ["sync_ages.png", "latencies.png", "alignment.png"]


def test_delay_paths_drawn_where_the_delay_varies(tmp_path: Path) -> None:
    path = {"t_ns": [10_000_000_000, 10_500_000_000, 11_000_000_000], "delay_ms": [250.0, 270.0, 260.0],
            "band_ms": [[240.0, 255.0, 250.0], [262.0, 281.0, 270.0]], "truth_ms": [252.0, 268.0, 262.0]}
    info = {"alignment": {"mode": "auto", "demonstrators": {"D1": {
                "delay_ms": 262.0, "ci_ms": [250, 270], "sessions": ["s1"],
                "varying": {"chosen": "varying", "best": {"rmse": 0.1}, "steady_rmse": 0.12, "z": 4.2}}},
            "sessions": {"s1": {"delay_ms": 260.0, "trajectory": path}, "s2": {"delay_ms": 262.0}}}}
    (track,) = delay_paths(info).values()
    assert track.t_s.tolist() == [0.0, 0.5, 1.0] and track.delay_ms.tolist() == [250.0, 270.0, 260.0]
    assert track.lo_ms.tolist() == [240.0, 255.0, 250.0] and track.truth_ms is not None
    assert delay_paths({"alignment": {"sessions": {"s2": {"delay_ms": 262.0}}}}) == {}
    assert "varies in time" in " ".join(alignment_lines(info))
    doc = Document("T")
    empty = tmp_path / "empty"
    empty.mkdir()
    timing_section(doc, ReportInputs(synced=empty, dataset=empty, ingested=empty), info, tmp_path)
    assert [b.path.name for b in doc.blocks if isinstance(b, Image)] == ["delay_paths.png"]


def test_parameters_as_rows() -> None:
    rows = _flat_params({"protocol": "p", "sweep": {"models": ["Ridge"], "seed": 0}, "cluster": {}})
    assert rows == [["`protocol`", '"p"'], ["`sweep.models`", '["Ridge"]'], ["`sweep.seed`", "0"],
                    ["`cluster`", "{}"]]
