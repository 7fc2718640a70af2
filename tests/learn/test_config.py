"""The sweep: section of params.yaml (read by ladpipe.params, typed by ladpipe.learn.config)."""

from __future__ import annotations

from pathlib import Path

import pytest

from ladpipe.errors import UsageError
from ladpipe.learn.config import SweepParams, sweep_params
from ladpipe.params import load_params


def test_defaults_without_a_file(tmp_path: Path) -> None:
    assert sweep_params(load_params(tmp_path / "missing.yaml")) == SweepParams()


def test_reads_the_section(tmp_path: Path) -> None:
    p = tmp_path / "params.yaml"
    p.write_text("sweep:\n  reducers: [FullScan, NoScan]\n  models: LR,Ridge\n  trials: 7\n  seconds: 3\n")
    params = sweep_params(load_params(p))
    assert params.reducers == ("FullScan", "NoScan") and params.models == ("LR", "Ridge")
    assert params.trials == 7 and params.seconds == 3.0


def test_collects_every_problem(tmp_path: Path) -> None:
    p = tmp_path / "params.yaml"
    p.write_text("sweep:\n  trials: many\n  folds: shuffled\n  colour: red\n")
    with pytest.raises(UsageError) as err:
        _ = sweep_params(load_params(p))
    text = str(err.value)
    assert "sweep.trials" in text and "sweep.folds" in text and "sweep.colour" in text and str(p) in text


def test_scaled_budget() -> None:
    big = SweepParams(trials=10, seconds=5.0, trial_seconds=2.0).scaled(10)
    assert big.trials == 100 and big.seconds == 50.0 and big.trial_seconds == 20.0


def test_project_time_caps_are_the_defaults() -> None:
    """params.yaml and the dataclass agree on the safety-net caps (the report quotes the table's values)."""
    root = Path(__file__).resolve().parents[2]
    params, default = sweep_params(load_params(root / "params.yaml")), SweepParams()
    assert (params.trials, params.seconds, params.trial_seconds) == (default.trials, default.seconds,
                                                                       default.trial_seconds)


def test_project_params_yaml_parses() -> None:
    root = Path(__file__).resolve().parents[2]
    assert isinstance(sweep_params(load_params(root / "params.yaml")), SweepParams)


def test_fit_max_train_overrides_one_model_and_names_every_problem(tmp_path: Path) -> None:
    p = tmp_path / "params.yaml"
    p.write_text("sweep:\n  fit_max_train: {GP-Matern32-ARD: 8000, RandomForest: null}\n")
    params = sweep_params(load_params(p))
    assert params.fit_cap("GP-Matern32-ARD") == 8000 and params.fit_cap("RandomForest") is None
    assert params.fit_cap("GP-SE") == SweepParams().fit_cap("GP-SE") == 3000  # the others keep the code's caps
    assert params.fit_cap("Ridge") is None
    assert "fit_max_train" not in params.budget_key()  # in a cell's key only through its own model's cap
    p.write_text("sweep:\n  fit_max_train: {GP-Huge: 10, Ridge: -1, SVR-Gauss: 2.5}\n")
    with pytest.raises(UsageError) as err:
        _ = sweep_params(load_params(p))
    text = str(err.value)
    assert "'GP-Huge'" in text and "fit_max_train.Ridge" in text and "fit_max_train.SVR-Gauss" in text
    p.write_text("sweep:\n  fit_max_train: [GP-SE]\n")
    with pytest.raises(UsageError, match="must be a mapping"):
        _ = sweep_params(load_params(p))


def test_gp_inducing_is_a_positive_count_or_null_and_keys_only_gp_cells(tmp_path: Path) -> None:
    p = tmp_path / "params.yaml"
    p.write_text("sweep:\n  gp_inducing: 500\n  gp_condition_all: true\n")
    params = sweep_params(load_params(p))
    assert params.gp_inducing == 500 and "gp_inducing" not in params.budget_key()
    assert params.final_fit("GP-SE") == {"cap": 3000, "condition_all": True, "inducing": 500, "evals": 20.0}
    assert params.final_fit("Ridge") == {"cap": None}
    assert "gp_final_evals" not in params.budget_key()  # only the GP cells' keys hold it
    assert SweepParams(gp_final_evals=40.0).final_fit("GP-Matern32-ARD")["evals"] == 40.0
    p.write_text("sweep:\n  gp_final_evals: 0.5\n")
    with pytest.raises(UsageError, match=r"sweep\.gp_final_evals must each be at least 1"):
        sweep_params(load_params(p))
    for bad in ("0", "2.5", "true", "[1]"):
        p.write_text(f"sweep:\n  gp_inducing: {bad}\n")
        with pytest.raises(UsageError, match=r"sweep\.gp_inducing must be a positive row count or null"):
            sweep_params(load_params(p))
