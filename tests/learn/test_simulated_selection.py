"""On a simulated experiment (simulate -> ingest -> sync -> dataset, ladpipe's own writers): the sweep's selected
cell beats predicting the training mean on the unseen course, and the shipped cell is the one chosen on the
training courses even where the test course would have picked another."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ladpipe.artifacts.train import train_and_export
from ladpipe.dataset import load_dataset
from ladpipe.io import MARKER
from ladpipe.learn.config import SweepParams
from ladpipe.learn.evaluate import rmse
from ladpipe.learn.sweep import sweep_dataset
from tests.helpers.pipeline import simulated_dataset

SESSIONS = ["train-A", "train-B", "test-C-track1-help"]
REDUCERS = ["NoScan", "SubSamp16"]
MODELS = ["Ridge", "GP-SE"]
PARAMS = SweepParams(trials=3, startup_trials=2, bootstrap=50, gp_evals=6.0, baseline_reducer="SubSamp16",
                     baseline_model="GP-SE", loco=True)


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    exp = simulated_dataset(tmp_path_factory.mktemp("selection"), minutes=1.0, seed=5, sessions=SESSIONS,
                            protocol="generalisation-2019")
    root = exp.root
    sweep_dataset(load_dataset(exp.dataset), root / "sweep", PARAMS, REDUCERS, MODELS, jobs=1, progress=False)
    return {"root": root, "dataset": exp.dataset, "sweep": root / "sweep"}


def _metrics(run: dict[str, Path]) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads((run["sweep"] / "metrics.json").read_text())
    return doc


def test_the_selected_cell_beats_the_training_mean_on_the_unseen_course(run: dict[str, Path]) -> None:
    ds = load_dataset(run["dataset"])
    assert set(ds.course[ds.train_mask]) == {"A", "B"} and set(ds.course[ds.test_mask]) == {"C"}
    y = ds.y.reshape(ds.y.shape[0], -1)[:, 0]
    y_train, y_test = y[ds.train_mask], y[ds.test_mask]
    trivial = rmse(y_test, np.full_like(y_test, np.average(y_train, weights=ds.weight[ds.train_mask])))
    selected = _metrics(run)["selected"]
    assert selected["cell"] in {f"{r}__{m}" for r in REDUCERS for m in MODELS}
    print(f"selected {selected['cell']}: test RMSE {selected['test_rmse']:.4f}; training mean {trivial:.4f}")
    assert selected["test_rmse"] < 0.8 * trivial, (selected, trivial)


def test_the_shipped_cell_is_chosen_by_cv_even_where_the_test_course_disagrees(run: dict[str, Path],
                                                                             tmp_path: Path) -> None:
    sweep = tmp_path / "sweep"
    cells = sweep / "cells"
    cells.mkdir(parents=True)
    shutil.copy2(run["sweep"] / MARKER, sweep / MARKER)  # a sweep folder ladpipe wrote, its records edited
    docs = {p.stem: json.loads(p.read_text()) for p in (run["sweep"] / "cells").glob("*.json")}
    by_cv = sorted(docs, key=lambda c: docs[c]["metrics"]["cv_rmse"])
    cv_best, cv_worst = by_cv[0], by_cv[-1]
    for name, doc in docs.items():  # the CV-worst cell becomes the test course's best
        if name == cv_worst:
            doc["metrics"]["test_rmse"] = min(d["metrics"]["test_rmse"] for d in docs.values()) / 2
        (cells / f"{name}.json").write_text(json.dumps(doc))
    # every record's key still matches: the sweep reruns nothing and rewrites its tables from the records
    sweep_dataset(load_dataset(run["dataset"]), sweep, PARAMS, REDUCERS, MODELS, jobs=1, progress=False)
    metrics = json.loads((sweep / "metrics.json").read_text())
    assert json.loads((sweep / "table.json").read_text())["meta"]["ran_this_time"] == 0
    assert metrics["selected"]["cell"] == cv_best and metrics["hindsight_best"]["cell"] == cv_worst != cv_best
    out = train_and_export(run["dataset"], tmp_path / "policy", params_path=tmp_path / "params.yaml",
                           sweep_dir=sweep)
    model = json.loads((out / "manifest.json").read_text())["pipeline"]["model"]
    assert model["cell"] == cv_best and model["name"] == docs[cv_best]["model"]
    assert "lowest cv_rmse" in model["chosen_by"] and "training courses" in model["chosen_by"]
    assert model["hyper"] == docs[cv_best]["hyper"]  # the sweep's tuned values, not a new tuning


def test_a_sweep_without_a_selection_is_refused_by_train(run: dict[str, Path], tmp_path: Path) -> None:
    from ladpipe.errors import UsageError

    (tmp_path / "sweep").mkdir()
    (tmp_path / "sweep" / "metrics.json").write_text(json.dumps({"best": {"reducer": "NoScan", "model": "Ridge"}}))
    with pytest.raises(UsageError, match="no selected cell"):
        train_and_export(run["dataset"], tmp_path / "policy", params_path=tmp_path / "params.yaml",
                         sweep_dir=tmp_path / "sweep")
    assert not (tmp_path / "policy").exists()


def test_loco_scores_every_training_course(run: dict[str, Path]) -> None:
    doc = json.loads((run["sweep"] / "cells" / "SubSamp16__Ridge.json").read_text())
    assert set(doc["metrics"]["loco_rmse"]) == {"A", "B", "mean"}
    assert replace(PARAMS, loco=False).budget_key()["loco"] is False
    assert SweepParams().loco is False  # the default grid leaves it out (it decides nothing)


def test_the_cli_exits_1_naming_a_failed_cell_unless_allowed(run: dict[str, Path], tmp_path: Path,
                                                               monkeypatch: pytest.MonkeyPatch,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    from ladpipe.cli import main
    from ladpipe.learn.models import MODELS as REGISTRY
    from ladpipe.learn.models import ModelSpec

    def broken(p: Any, seed: int) -> Any:
        raise ValueError("this model cannot be built (test)")

    monkeypatch.setitem(REGISTRY, "Lasso", ModelSpec("Lasso", broken))
    params = tmp_path / "params.yaml"
    params.write_text("sweep: {trials: 2, startup_trials: 1, bootstrap: 20, loco: false}\n")
    argv = ["sweep", "--dataset", str(run["dataset"]), "--out", str(tmp_path / "sweep"), "--params", str(params),
            "--reducers", "NoScan", "--models", "Lasso,Ridge", "--jobs", "1"]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 1 and len(err) == 1
    assert err[0].startswith("error: ") and "1 of 2 cells failed: NoScan__Lasso" in err[0]
    assert "this model cannot be built" in err[0] and "--allow-failed" in err[0]
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--allow-failed"])  # the same cells, reused or retried
    assert exc.value.code == 0
    table = json.loads((tmp_path / "sweep" / "table.json").read_text())
    assert {r["cell"]: r["status"] for r in table["rows"]} == {"NoScan__Lasso": "error", "NoScan__Ridge": "ok"}
