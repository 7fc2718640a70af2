"""The sweep end to end on a tiny Dataset: tables, caching, no leakage, failing cells, fit_cell."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler

import ladpipe.learn.cell as cell_module
import ladpipe.learn.sweep as sweep_module
from ladpipe.dataset.model import Dataset
from ladpipe.errors import UsageError
from ladpipe.learn.cell import fit_cell, fixed_params
from ladpipe.learn.config import SweepParams
from ladpipe.learn.errors import CellsFailedError, ModelUnavailableError
from ladpipe.learn.models import MODELS, ModelSpec, make_model
from ladpipe.learn.reducers import FullScan
from ladpipe.learn.registry import REDUCERS
from ladpipe.learn.sweep import expected_seconds, sweep_dataset
from ladpipe.learn.tables import recorded_floor, row_caps, select_names, write_tables
from tests.helpers.datasets import make_dataset

FAST = SweepParams(trials=3, seconds=30.0, trial_seconds=30.0, bootstrap=50, startup_trials=2, loco=True,
                   baseline_reducer="SubSamp4", baseline_model="LR")


def _sweep(ds: Dataset, out: Path, reducers: list[str], models: list[str], params: SweepParams = FAST) -> Path:
    return sweep_dataset(ds, out, params, reducers, models, jobs=1, progress=False)


def test_sweep_writes_table_cells_and_metrics(tmp_path: Path, dataset: Dataset) -> None:
    table = _sweep(dataset, tmp_path, ["FullScan", "SubSamp4", "PCA90"], ["LR", "Ridge"])
    rows = json.loads((tmp_path / "table.json").read_text())["rows"]
    assert len(rows) == 6 and all(r["status"] == "ok" for r in rows)
    assert table.read_text().count("\n") == 7
    cell = json.loads((tmp_path / "cells" / "PCA90__Ridge.json").read_text())
    assert cell["tuning"]["trials_given"] == 3 and 1 <= cell["tuning"]["trials_run"] <= 3
    assert set(cell["metrics"]["test_rmse_by_track"]) == {"track1", "track2"}
    assert set(cell["metrics"]["loco_rmse"]) == {"A", "B", "mean"}
    lo, hi = cell["metrics"]["test_rmse_ci"]
    assert lo <= cell["metrics"]["test_rmse"] <= hi
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["baseline"]["cell"] == "SubSamp4__LR"
    assert metrics["selected"]["cv_rmse"] == min(r["cv_rmse"] for r in rows)
    assert metrics["chosen_by"] == "lowest cv_rmse (block 3-fold CV on the training courses only)"
    assert metrics["hindsight_best"]["test_rmse"] == min(r["test_rmse"] for r in rows)
    assert metrics["hindsight_best"]["hindsight"] is True
    assert metrics["floor_rmse"] == pytest.approx(0.05) and metrics["floor_kind"] == "noise_std"
    for r in rows:
        assert r["test_over_floor"] == pytest.approx(r["test_rmse"] / 0.05)
    schema = json.loads((Path(__file__).resolve().parents[2] / "schemas" / "sweep-metrics.schema.json").read_text())
    import jsonschema  # the lab's metrics, not the chair's manifest: the full draft 2020-12 validator

    assert [e.message for e in jsonschema.Draft202012Validator(schema).iter_errors(metrics)] == []
    full = {r["model"]: r["test_rmse"] for r in rows if r["reducer"] == "FullScan"}
    for r in rows:
        assert r["rel_fullscan"] == pytest.approx((full[r["model"]] - r["test_rmse"]) / full[r["model"]])


def test_rerun_reuses_cells_and_redoes_what_changed(tmp_path: Path, dataset: Dataset) -> None:
    _sweep(dataset, tmp_path, ["SubSamp4"], ["LR", "Ridge"])
    path = tmp_path / "cells" / "SubSamp4__Ridge.json"
    first = path.read_text()
    path.touch()
    mtime = path.stat().st_mtime_ns
    _sweep(dataset, tmp_path, ["SubSamp4"], ["LR", "Ridge"])
    meta = json.loads((tmp_path / "table.json").read_text())["meta"]
    assert meta["ran_this_time"] == 0 and path.stat().st_mtime_ns == mtime
    _sweep(dataset, tmp_path, ["SubSamp4"], ["LR", "Ridge"], params=SweepParams(**{**FAST.__dict__, "trials": 4}))
    assert json.loads((tmp_path / "table.json").read_text())["meta"]["ran_this_time"] == 2
    assert path.read_text() != first


def test_interrupted_cells_are_redone(tmp_path: Path, dataset: Dataset) -> None:
    _sweep(dataset, tmp_path, ["SubSamp4"], ["LR", "Ridge"])
    (tmp_path / "cells" / "SubSamp4__LR.json").unlink()
    _sweep(dataset, tmp_path, ["SubSamp4"], ["LR", "Ridge"])
    assert json.loads((tmp_path / "table.json").read_text())["meta"]["ran_this_time"] == 1


def test_sweep_is_deterministic(tmp_path: Path, dataset: Dataset) -> None:
    a = _sweep(dataset, tmp_path / "a", ["PCA75"], ["Lasso"])
    b = _sweep(dataset, tmp_path / "b", ["PCA75"], ["Lasso"])
    ra, rb = (json.loads((p.parent / "table.json").read_text())["rows"][0] for p in (a, b))
    assert ra["test_rmse"] == rb["test_rmse"] and ra["hyper"] == rb["hyper"]
    assert ra["time_capped"] is False  # the caps did not bind, so the result is reproducible


def test_table_says_where_a_time_cap_bound(tmp_path: Path, dataset: Dataset) -> None:
    tight = replace(FAST, trial_seconds=1e-9)  # every trial stops on its cap after its first fold
    _sweep(dataset, tmp_path, ["SubSamp4"], ["LR", "Ridge"], tight)
    rows = {r["model"]: r for r in json.loads((tmp_path / "table.json").read_text())["rows"]}
    assert rows["Ridge"]["time_capped"] is True and rows["LR"]["time_capped"] is False  # LR: nothing tuned
    assert json.loads((tmp_path / "metrics.json").read_text())["cells_time_capped"] == 1
    header = (tmp_path / "table.csv").read_text().splitlines()[0].split(",")
    assert "time_capped" in header and header.index("time_capped") > header.index("tune_seconds_given")


MARK = 1e6  # only test-course rows carry it


class _SpyReducer(FullScan):
    seen_max: ClassVar[list[float]] = []

    def fit(self, X: Any, y: object = None) -> _SpyReducer:
        _SpyReducer.seen_max.append(float(np.max(X)))
        super().fit(X, y)
        return self


class _SpyScaler(StandardScaler):
    seen_max: ClassVar[list[float]] = []

    def fit(self, X: Any, y: object = None, sample_weight: object = None) -> _SpyScaler:
        _SpyScaler.seen_max.append(float(np.max(X)))
        super().fit(X, y, sample_weight)
        return self


def test_no_reducer_or_scaler_ever_sees_the_test_course(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    ds = make_dataset()
    X = ds.X.copy()
    X[ds.test_mask, 0] = MARK
    ds = Dataset(**{**ds.__dict__, "X": X})
    monkeypatch.setitem(REDUCERS, "Spy", lambda n_scan, seed: _SpyReducer(n_scan=n_scan))
    monkeypatch.setattr(cell_module, "StandardScaler", _SpyScaler)
    _SpyReducer.seen_max.clear()
    _SpyScaler.seen_max.clear()
    _sweep(ds, tmp_path, ["Spy"], ["Ridge"])
    assert json.loads((tmp_path / "table.json").read_text())["rows"][0]["status"] == "ok"
    n_fits = FAST.n_folds + 1 + 2  # CV folds, the final fit, leave-one-course-out
    assert len(_SpyReducer.seen_max) == n_fits and len(_SpyScaler.seen_max) == n_fits
    assert max(_SpyReducer.seen_max + _SpyScaler.seen_max) < MARK / 10


def test_a_failed_cell_fails_the_sweep_unless_allowed(tmp_path: Path, dataset: Dataset,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(p: Any, seed: int) -> Any:
        raise ModelUnavailableError("GP engine not available (test)", path="ladpipe/learn/gp.py")

    monkeypatch.setitem(MODELS, "GP-SE", ModelSpec("GP-SE", broken, tuning="marginal-likelihood"))
    with pytest.raises(CellsFailedError, match=r"1 of 2 cells failed: SubSamp4__GP-SE .*GP engine not available"):
        _sweep(dataset, tmp_path / "strict", ["SubSamp4"], ["GP-SE", "LR"])
    # the tables are written all the same, so the report can say which cell failed
    metrics = json.loads((tmp_path / "strict" / "metrics.json").read_text())
    assert metrics["failed_cells"] == ["SubSamp4__GP-SE"] and metrics["selected"]["cell"] == "SubSamp4__LR"
    assert metrics["cells_failed"] == 1 and metrics["cells_ok"] == 1
    for how in ("argument", "params"):
        out = tmp_path / how
        if how == "argument":
            sweep_dataset(dataset, out, FAST, ["SubSamp4"], ["GP-SE", "LR"], jobs=1, progress=False,
                          allow_failed=True)
        else:
            _sweep(dataset, out, ["SubSamp4"], ["GP-SE", "LR"], params=replace(FAST, allow_failed=True))
        rows = {r["model"]: r for r in json.loads((out / "table.json").read_text())["rows"]}
        assert rows["LR"]["status"] == "ok"
        assert rows["GP-SE"]["status"] == "error" and "GP engine not available" in rows["GP-SE"]["error"]
    assert "allow_failed" not in FAST.budget_key()  # tolerating failures changes no cell's result


def _doc(cell: str, cv: float, test: float) -> dict[str, Any]:
    reducer, model = cell.split("__")
    return {"cell": cell, "reducer": reducer, "model": model, "status": "ok",
            "metrics": {"cv_rmse": cv, "test_rmse": test, "test_rmse_ci": [test - 0.01, test + 0.01]}}


def test_the_selected_cell_is_chosen_on_the_training_courses(tmp_path: Path, dataset: Dataset) -> None:
    docs = [_doc("SubSamp4__LR", cv=0.30, test=0.10),     # the test course's best, worst in CV
            _doc("SubSamp4__Ridge", cv=0.20, test=0.25),  # best in CV: shipped
            _doc("FullScan__Ridge", cv=0.20, test=0.40)]  # a CV tie: the earlier cell wins
    write_tables(tmp_path, docs, dataset, FAST, ran=0, seconds=0.0)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["selected"]["cell"] == "SubSamp4__Ridge" and metrics["selected"]["test_rmse"] == 0.25
    assert metrics["selected"]["test_rmse_ci"] == [0.24, 0.26]
    assert metrics["hindsight_best"]["cell"] == "SubSamp4__LR" and metrics["hindsight_best"]["hindsight"]
    assert metrics["selected_vs_baseline"] == pytest.approx((0.10 - 0.25) / 0.10)  # baseline SubSamp4__LR
    assert metrics["selected"]["test_over_floor"] == pytest.approx(0.25 / 0.05)


def test_the_floor_is_the_measured_one_where_the_dataset_has_it() -> None:
    measured = {"floor": {"noise_std": {"train": 0.05, "test": 0.05}, "truth_rmse": {"train": 0.052, "test": 0.061},
                          "source": "sim"}, "noise_floor": {"rmse_test": 0.05}}
    assert recorded_floor(measured) == {"test": 0.061, "train": 0.052, "kind": "truth_rmse", "source": "sim",
                                        "noise_std": 0.05}
    real = {"floor": {"noise_std": {"train": None, "test": None}, "truth_rmse": {"train": None, "test": None},
                      "source": None}}
    assert recorded_floor(real)["test"] is None and recorded_floor(real)["kind"] is None
    noise = {"floor": {"noise_std": {"train": 0.04, "test": 0.05}, "truth_rmse": {"train": None, "test": None}}}
    assert recorded_floor(noise)["kind"] == "noise_std" and recorded_floor(noise)["test"] == 0.05
    old = {"noise_floor": {"rmse_test": 0.05, "rmse_train": 0.05, "source": "sessions.yaml sim.noise_std"}}
    assert recorded_floor(old)["kind"] == "noise_std" and recorded_floor(old)["train"] == 0.05
    assert recorded_floor({})["test"] is None


def test_row_caps_name_every_models_rows() -> None:
    caps = row_caps(FAST)
    assert caps["GP-SE"] == {"fit": 3000, "tune": FAST.tune_max_train, "loco": FAST.tune_max_train}
    assert caps["Ridge"]["fit"] is None and set(caps) == set(MODELS)


def test_fit_cell_returns_the_documented_pipeline(dataset: Dataset) -> None:
    pipe, info = fit_cell(dataset, "PCA90", "Ridge", FAST)
    assert isinstance(pipe, Pipeline) and [n for n, _ in pipe.steps] == ["reduce", "scale", "model"]
    assert "alpha" in info["hyper"] and info["tuning"]["trials_given"] == 3
    pred = pipe.predict(dataset.X[dataset.test_mask])
    assert pred.shape == (int(dataset.test_mask.sum()),)
    fixed, info2 = fit_cell(dataset, "PCA90", "Ridge", FAST, hyper=info["hyper"])
    np.testing.assert_allclose(fixed.predict(dataset.X), pipe.predict(dataset.X))
    assert "tuning" not in info2


def test_select_names() -> None:
    assert select_names(None, ["a", "b"], "model") == ["a", "b"]
    assert select_names("b, a", ["a", "b"], "model") == ["a", "b"]
    with pytest.raises(UsageError, match="unknown model name"):
        select_names("c", ["a", "b"], "model")


def test_dask_executor_runs_the_same_cells(tmp_path: Path, dataset: Dataset) -> None:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        sweep_dataset(dataset, tmp_path / "dask", FAST, ["SubSamp4"], ["LR", "Ridge"], executor="dask",
                      scheduler=cluster.scheduler_address, progress=False)
    _sweep(dataset, tmp_path / "local", ["SubSamp4"], ["LR", "Ridge"])
    rows = [json.loads((tmp_path / d / "table.json").read_text())["rows"] for d in ("dask", "local")]
    assert [r["test_rmse"] for r in rows[0]] == [r["test_rmse"] for r in rows[1]]


def test_dask_without_scheduler_is_a_usage_error(tmp_path: Path) -> None:
    from ladpipe.learn.sweep import run_sweep

    with pytest.raises(UsageError, match="--scheduler"):
        run_sweep(tmp_path / "dataset", tmp_path / "out", params_path=tmp_path / "p.yaml", reducers=None, models=None,
                  executor="dask", scheduler=None, jobs=1)


def test_gradboost_cell_holds_a_stock_booster(dataset: Dataset) -> None:
    pipe, _ = fit_cell(dataset, "SubSamp4", "GradBoost", FAST, hyper={"max_iter": 20})
    assert type(pipe.named_steps["model"]).__name__ == "HistGradientBoostingRegressor"
    assert np.all(np.isfinite(pipe.predict(dataset.X)))


def test_cells_keep_their_test_predictions(tmp_path: Path, dataset: Dataset) -> None:
    sweep_dataset(dataset, tmp_path, FAST, ["SubSamp4"], ["Ridge"], jobs=1, progress=False)
    path = tmp_path / "cells" / "SubSamp4__Ridge.pred.npz"
    with np.load(path, allow_pickle=False) as z:
        pred = z["pred"]
    assert pred.shape[0] == int(dataset.test_mask.sum())
    first = path.read_bytes()
    (tmp_path / "cells" / "SubSamp4__Ridge.json").unlink()
    sweep_dataset(dataset, tmp_path, FAST, ["SubSamp4"], ["Ridge"], jobs=1, progress=False)
    assert path.read_bytes() == first  # deterministic bytes


def test_null_model_list_is_the_2019_grid() -> None:
    from ladpipe.learn.models import GRID_MODELS, MODELS

    assert select_names(None, MODELS, "model", GRID_MODELS) == list(GRID_MODELS)
    assert len(GRID_MODELS) == 11 and "GP-SE-ARD" in MODELS and "GP-SE-ARD" not in GRID_MODELS
    assert select_names("GP-SE-ARD", MODELS, "model", GRID_MODELS) == ["GP-SE-ARD"]


def test_cells_run_longest_first(tmp_path: Path, dataset: Dataset, monkeypatch: pytest.MonkeyPatch) -> None:
    # A stale record's time (any key) orders the rerun; without one the static estimate puts GPs before LR.
    assert expected_seconds("FullScan", "GP-Matern32-ARD", 360) > expected_seconds("SubSamp4", "GP-Matern32-ARD", 360)
    assert expected_seconds("SubSamp16", "GP-SE", 360) > expected_seconds("SubSamp16", "LR", 360)
    assert expected_seconds("SubSamp16", "LR", 360, {"seconds": {"total": 99.0}}) == 99.0
    order: list[str] = []
    real = sweep_module._run_cell

    def spy(ds: Dataset, reducer: str, model: str, **kw: Any) -> dict[str, Any]:
        order.append(f"{reducer}:{model}")
        return real(ds, reducer, model, **kw)

    monkeypatch.setattr(sweep_module, "_run_cell", spy)
    _sweep(dataset, tmp_path, ["SubSamp4"], ["LR", "Ridge"])
    assert len(order) == 2

    def rerun_after(lr_seconds: float, ridge_seconds: float) -> list[str]:
        """Make both records stale with these run times, rerun, and return the order the cells ran in."""
        for name, seconds in (("SubSamp4__LR", lr_seconds), ("SubSamp4__Ridge", ridge_seconds)):
            path = tmp_path / "cells" / f"{name}.json"
            doc = json.loads(path.read_text())
            path.write_text(json.dumps({**doc, "key": "stale", "seconds": {"total": seconds}}))
        order.clear()
        _sweep(dataset, tmp_path, ["SubSamp4"], ["LR", "Ridge"])
        return list(order)

    assert rerun_after(50.0, 1.0) == ["SubSamp4:LR", "SubSamp4:Ridge"]
    assert rerun_after(1.0, 50.0) == ["SubSamp4:Ridge", "SubSamp4:LR"]


def test_gp_cells_carry_the_sweeps_deterministic_fit_cap() -> None:
    params = SweepParams(gp_evals=12.0, gp_evals_ard=5.0)
    assert fixed_params("GP-SE", params) == {"max_evals_full": 12.0}
    assert fixed_params("GP-Matern32-ARD", params) == {"max_evals_full": 5.0}
    assert fixed_params("Ridge", params) == {}
    # the final fit runs to gp_final_evals (20 by default), or the tuning cap where that is more
    assert fixed_params("GP-Matern32-ARD", params, final=True) == {"max_evals_full": 20.0}
    assert fixed_params("GP-SE", replace(params, gp_evals=30.0), final=True) == {"max_evals_full": 30.0}
    assert fixed_params("Ridge", params, final=True) == {}
    assert make_model("GP-Matern32-ARD", fixed_params("GP-Matern32-ARD", params), 0).get_params()["max_evals_full"] == 5
    big = params.scaled(10)  # the budget check's 10x also gives the GPs ten times the evaluations
    assert (big.gp_evals, big.gp_evals_ard, big.trials) == (120.0, 50.0, 10 * params.trials)


def test_fit_cell_records_the_gp_cap(dataset: Dataset) -> None:
    _, info = fit_cell(dataset, "SubSamp4", "GP-SE", FAST, hyper={})
    assert info["hyper"] == {"max_evals_full": FAST.gp_evals}
    _, info = fit_cell(dataset, "SubSamp4", "GP-SE", FAST, hyper={"max_evals_full": 3.0})  # a recorded value wins
    assert info["hyper"] == {"max_evals_full": 3.0}
    # tuned at gp_evals_ard per fit, the final fit runs to gp_final_evals, and records it
    pipe, info = fit_cell(dataset, "SubSamp4", "GP-Matern32-ARD", replace(FAST, gp_evals_ard=2.0, gp_final_evals=6.0))
    assert info["hyper"] == {"max_evals_full": 6.0} and pipe.named_steps["model"].max_evals_full == 6.0
