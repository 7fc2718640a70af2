"""The report's Table I section from a sweep folder: the shipped cell is the selected one, the test course's best
is labelled hindsight, every RMSE stands against the measured floor, failures and row caps are stated."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ladpipe.dataset.model import Dataset
from ladpipe.learn.config import SweepParams
from ladpipe.learn.tables import write_tables
from ladpipe.report import build_report
from ladpipe.report.inputs import ReportInputs


def _dataset(info: dict[str, Any]) -> Dataset:
    n, n_train = 4000, 3500  # enough training rows for the GPs' 3,000-row cap to bind
    test = np.arange(n) >= n_train
    return Dataset(X=np.arange(2.0 * n).reshape(n, 2), y=np.zeros((n, 1)), weight=np.ones(n),
                   split=np.where(test, "test", "train"), session=np.where(test, "c", "a"),
                   course=np.where(test, "C", "A"), track=np.where(test, "track1", ""), lap=np.full(n, -1),
                   t_ns=np.arange(n, dtype=np.int64), help=np.zeros(n, dtype=bool), feature_names=("s0", "u"),
                   target_names=("assist_ang",), n_scan=1, info=info)


def _doc(cell: str, cv: float, test: float) -> dict[str, Any]:
    reducer, model = cell.split("__")
    return {"cell": cell, "reducer": reducer, "model": model, "status": "ok",
            "metrics": {"cv_rmse": cv, "test_rmse": test, "test_rmse_ci": [test - 0.01, test + 0.01]}}


def _report(tmp_path: Path, info: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    ds = _dataset(info)
    docs = [_doc("NoScan__Ridge", cv=0.30, test=0.10), _doc("SubSamp16__GP-SE", cv=0.25, test=0.20),
            _doc("SubSamp16__Ridge", cv=0.20, test=0.15),
            {"cell": "FullScan__Ridge", "reducer": "FullScan", "model": "Ridge", "status": "error",
             "error": "ValueError: boom"}]
    params = SweepParams(tune_max_train=1500)
    write_tables(tmp_path / "sweep", docs, ds, params, ran=0, seconds=0.0)
    inputs = ReportInputs(sweep=tmp_path / "sweep", dataset=tmp_path / "none", sessions=tmp_path / "none.yaml",
                          ingested=tmp_path / "none", artifact=tmp_path / "none", params=tmp_path / "none.yaml",
                          closed_loop=tmp_path / "none.yaml")
    build_report(tmp_path / "site", inputs=inputs, params_path=tmp_path / "none.yaml")
    md = (tmp_path / "site" / "report.md").read_text()
    return md, json.loads((tmp_path / "site" / "report.json").read_text())


def test_the_headline_is_the_selected_cell_against_the_truth_floor(tmp_path: Path) -> None:
    info = {"rate_hz": 4.0, "floor": {"noise_std": {"train": 0.05, "test": 0.05},
                                      "truth_rmse": {"train": 0.05, "test": 0.075}, "source": "simulator"}}
    md, summary = _report(tmp_path, info)
    assert summary["selected_cell"] == "SubSamp16__Ridge" and summary["hindsight_best_cell"] == "NoScan__Ridge"
    assert summary["selected_vs_baseline"] == (0.20 - 0.15) / 0.20  # baseline SubSamp16 x GP-SE
    assert summary["floor_kind"] == "truth_rmse" and summary["selected_over_floor"] == 0.15 / 0.075
    assert summary["failed_cells"] == ["FullScan__Ridge"]
    assert "Shipped cell **SubSamp16__Ridge**: CV RMSE 0.2000, test RMSE 0.1500 (2.0x)" in md
    assert "chosen by the lowest cv_rmse" in md
    assert "In hindsight, the lowest test RMSE was **NoScan__Ridge**" in md and "never shipped" in md
    assert "the simulator's true help function" in md and "the noise std alone is 0.0500" in md
    assert "1 failed: FullScan__Ridge" in md and "ValueError: boom" in md
    assert "subsets of the 3,500 training rows" in md
    assert "GP-SE 3,000 / 1,500 / 1,500" in md and "Ridge all / 1,500 / 1,500" in md
    assert "| SubSamp16 | **0.1500 (2.0x)** | 0.2000 (2.7x) † |" in md
    assert "best NoScan cell by CV): NoScan__Ridge 0.1000 (1.3x)" in md


def test_without_a_floor_rmses_stand_alone(tmp_path: Path) -> None:
    md, summary = _report(tmp_path, {"rate_hz": 4.0})
    assert "floor_rmse" not in summary and "No measured floor" in md
    assert "| SubSamp16 | **0.1500** | 0.2000 † |" in md


def test_the_caps_line_says_how_a_gp_was_conditioned() -> None:
    """The report's caps paragraph names a sparse GP's rows and inducing points, and a capped fit's rows."""
    from ladpipe.report.sweep import _caps_line

    meta = {"row_caps": {"GP-SE": {"fit": 2000, "tune": 1500, "loco": 1500}}, "n_train": 4306}
    cost = {"cell": "SubSamp4__GP-SE", "rows_capped": 2000, "rows_more": 4306, "n_train": 4306,
            "test_rmse_capped": 0.0621, "test_rmse_more": 0.0622}
    sparse = _caps_line(meta, ["GP-SE"], {"GP-SE": {**cost, "rows_conditioned": 4306, "sparse": True}})
    assert "0.0621 conditioned on 4,306 rows through its 2,000 as inducing points, 0.0622 on all rows" in sparse
    fewer = _caps_line(meta, ["GP-SE"], {"GP-SE": {**cost, "rows_conditioned": 4306, "sparse": True, "inducing": 500}})
    assert "0.0621 conditioned on 4,306 rows through 500 of its 2,000 as inducing points" in fewer
    capped = _caps_line(meta, ["GP-SE"], {"GP-SE": {**cost, "rows_conditioned": 2000, "sparse": False}})
    assert "0.0621 at 2,000 rows, 0.0622 on all rows" in capped
