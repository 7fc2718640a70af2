"""What the row caps cost: each capped model's best cell, refit on more rows, in metrics.json and the report."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from ladpipe.dataset.model import Dataset
from ladpipe.learn import models as models_module
from ladpipe.learn.config import SweepParams
from ladpipe.learn.sweep import cell_key, sweep_dataset
from ladpipe.learn.tables import budget_given

FAST = SweepParams(trials=2, startup_trials=1, bootstrap=20, baseline_reducer="SubSamp4", baseline_model="LR",
                   cap_check_rows=200)


@pytest.mark.parametrize("model", ["GP-SE", "RandomForest"])
def test_capped_models_report_what_the_cap_cost(tmp_path: Path, dataset: Dataset, monkeypatch: pytest.MonkeyPatch,
                                                model: str) -> None:
    spec = models_module.MODELS[model]
    monkeypatch.setitem(models_module.MODELS, model, replace(spec, max_train=60))  # 240 training rows
    sweep_dataset(dataset, tmp_path, FAST, ["SubSamp4", "FullScan"], ["LR", model], jobs=1, progress=False)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    cost = metrics["cap_cost"]
    assert set(cost) == {model}  # LR is not capped
    c = cost[model]
    cells = {r["cell"]: r for r in json.loads((tmp_path / "table.json").read_text())["rows"]}
    best = min((r for r in cells.values() if r["model"] == model), key=lambda r: r["cv_rmse"])
    assert c["cell"] == best["cell"] and c["rows_capped"] == 60 and c["rows_more"] == 200 and c["n_train"] == 240
    assert c["test_rmse_capped"] == best["test_rmse"]  # what the sweep scored: the cell as shipped
    assert c["test_rmse_more"] > 0 and c["test_rmse_more"] != c["test_rmse_capped"]
    # a GP's shipped posterior conditions on every row through its 60 rows; the forest sees its 60 rows only
    assert (c["rows_conditioned"], c["sparse"]) == ((240, True) if model == "GP-SE" else (60, False))
    # a rerun reuses the check (same cell key and rows)
    path = tmp_path / "cells" / f"{c['cell']}.capcost.json"
    stamp = path.stat().st_mtime_ns
    sweep_dataset(dataset, tmp_path, FAST, ["SubSamp4", "FullScan"], ["LR", model], jobs=1, progress=False)
    assert path.stat().st_mtime_ns == stamp


def test_budget_given_names_every_model_and_its_bounds() -> None:
    given = budget_given(SweepParams())
    assert set(given) == set(models_module.MODELS)
    assert "8 TPE trials" in given["Ridge"] and "3 block folds" in given["Ridge"]
    assert "each tuning fit capped at 8 full-size evaluations" in given["GP-Matern32-ARD"]
    assert "final fit on <= 3,000 rows (capped at 20)" in given["GP-Matern32-ARD"]
    assert "final fit on <= 3,000 rows (capped at 30)" in budget_given(SweepParams(gp_evals=30.0))["GP-SE"]
    assert given["GP-SE"].endswith("then conditioned on every row through 2,000 of those rows as inducing points")
    assert budget_given(SweepParams(gp_inducing=None))["GP-SE"].endswith(
        "then conditioned on every row through those rows as inducing points")
    assert "inducing" not in budget_given(SweepParams(gp_condition_all=False))["GP-SE"]
    assert "through 500 of those rows as inducing points" in budget_given(SweepParams(gp_inducing=500))["GP-SE"]
    assert "16 trees per tuning fit, 100 in the final fit" in given["RandomForest"]
    assert "50,000 iterations" in given["SVR-Gauss"]


def test_fit_max_train_moves_one_models_cap_and_only_its_cells(tmp_path: Path, dataset: Dataset) -> None:
    """sweep.fit_max_train: the GP's final fit sees the rows it names, the table and the cap cost say so, and only
    that model's cells change key (a rerun recomputes them alone)."""
    lifted = replace(FAST, fit_max_train={"GP-SE": 90})
    assert cell_key("d", "SubSamp4", "LR", lifted) == cell_key("d", "SubSamp4", "LR", FAST)
    assert cell_key("d", "SubSamp4", "GP-SE", lifted) != cell_key("d", "SubSamp4", "GP-SE", FAST)
    sweep_dataset(dataset, tmp_path, lifted, ["SubSamp4"], ["LR", "GP-SE"], jobs=1, progress=False)
    table = json.loads((tmp_path / "table.json").read_text())
    assert table["meta"]["row_caps"]["GP-SE"]["fit"] == 90 and table["meta"]["models"]["GP-SE"]["max_train"] == 90
    assert "final fit on <= 90 rows" in table["meta"]["given"]["GP-SE"]
    cell = json.loads((tmp_path / "cells" / "SubSamp4__GP-SE.json").read_text())
    assert cell["fitted"]["gp"]["n_train"] == 90, cell["fitted"]
    assert json.loads((tmp_path / "metrics.json").read_text())["cap_cost"]["GP-SE"]["rows_capped"] == 90
    ridge = (tmp_path / "cells" / "SubSamp4__LR.json").stat().st_mtime_ns
    sweep_dataset(dataset, tmp_path, replace(FAST, fit_max_train={"GP-SE": None}), ["SubSamp4"], ["LR", "GP-SE"],
                  jobs=1, progress=False)
    assert (tmp_path / "cells" / "SubSamp4__LR.json").stat().st_mtime_ns == ridge  # LR's cell is reused
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert "GP-SE" not in metrics["cap_cost"]  # every training row: nothing capped
    assert json.loads((tmp_path / "cells" / "SubSamp4__GP-SE.json").read_text())["fitted"]["gp"]["n_train"] == 240


def test_gp_condition_all_false_ships_the_capped_posterior(tmp_path: Path, dataset: Dataset,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """sweep.gp_condition_all false: the GP's final fit conditions on its capped rows only (the fit before
    inducing points); the cap cost then compares that fit, against the same exact refit on more rows."""
    spec = models_module.MODELS["GP-SE"]
    monkeypatch.setitem(models_module.MODELS, "GP-SE", replace(spec, max_train=60))
    capped = replace(FAST, gp_condition_all=False)
    assert cell_key("d", "SubSamp4", "GP-SE", capped) != cell_key("d", "SubSamp4", "GP-SE", FAST)
    assert cell_key("d", "SubSamp4", "LR", capped) == cell_key("d", "SubSamp4", "LR", FAST)  # only GP cells rerun
    costs = {}
    for name, params in (("all", FAST), ("capped", capped)):
        sweep_dataset(dataset, tmp_path / name, params, ["SubSamp4"], ["GP-SE"], jobs=1, progress=False)
        costs[name] = json.loads((tmp_path / name / "metrics.json").read_text())["cap_cost"]["GP-SE"]
    assert (costs["capped"]["rows_conditioned"], costs["capped"]["sparse"]) == (60, False)
    assert (costs["all"]["rows_conditioned"], costs["all"]["sparse"]) == (240, True)
    assert costs["all"]["test_rmse_more"] == costs["capped"]["test_rmse_more"]  # the same hyper-parameters
    assert costs["all"]["test_rmse_capped"] != costs["capped"]["test_rmse_capped"]
