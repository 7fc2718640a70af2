"""`dvc repro` on the 2016 one-shot protocol (issue 9): the same code and dvc.yaml as the 2019 run, with
``protocol: one-shot-2016`` in params.yaml, and what must differ: the 20 Hz grid, the 20 features, two targets,
the lap split (lap 1 practice, lap 2 train, laps 3-12 test), the closed loop on the laps, the per-lap report."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from tests.helpers.repro import STAGES, repro_clone

SMALL: dict[str, Any] = {
    "protocol": "one-shot-2016",
    "closed_loop": {"repeats": 1},
    "sweep": {"reducers": ["FullScan"], "models": ["Ridge", "GP-SE-ARD"], "trials": 3, "seconds": 4.0,
              "bootstrap": 50, "loco": False, "n_folds": 2,
              "baseline_reducer": "FullScan", "baseline_model": "GP-SE-ARD"},
}

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def clone(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """A fresh git repository holding the working tree's files, one-shot params, after one `dvc repro`."""
    return repro_clone(tmp_path_factory.mktemp("one-shot"), SMALL)


def test_every_stage_ran(clone: tuple[Path, str]) -> None:
    work, log = clone
    for stage in STAGES:
        assert f"Running stage '{stage}'" in log
    assert set(yaml.safe_load((work / "dvc.lock").read_text())["stages"]) == set(STAGES)


def test_twelve_laps_on_a_20_hz_grid(clone: tuple[Path, str]) -> None:
    work, _ = clone
    raw = yaml.safe_load((work / "data/raw/sessions.yaml").read_text())["sessions"]
    assert [s["id"] for s in raw] == [f"lap-{i:02d}" for i in range(1, 13)]
    synced = sorted((work / "data/synced").glob("lap-*.parquet"))
    assert [p.stem for p in synced] == [f"lap-{i:02d}" for i in range(1, 13)]
    for path in synced:
        t = pq.read_table(path, columns=["t_ns"]).column("t_ns").to_numpy()
        steps = np.unique(np.diff(t))
        assert steps.tolist() == [50_000_000], f"{path.name}: grid steps {steps[:5]} ns, not 50 ms"
        assert t.size > 20 * 20, f"{path.name}: {t.size} ticks, under 20 s of a lap"


def test_dataset_has_twenty_features_two_targets_and_the_lap_split(clone: tuple[Path, str]) -> None:
    work, _ = clone
    info = json.loads((work / "data/dataset/info.json").read_text())
    names = info["feature_names"]
    assert len(names) == 20 and info["n_scan"] == 15, names
    assert names[15:] == ["joint_lin", "joint_ang", "min_range", "user_lin", "user_ang"]
    assert info["target_names"] == ["assist_lin", "assist_ang"] and info["rate_hz"] == 20.0
    data = pq.read_table(work / "data/dataset" / info["data_file"], columns=["lap", "split"]).to_pydict()
    laps: dict[str, set[int]] = {}
    for lap, split in zip(data["lap"], data["split"], strict=True):
        laps.setdefault(split, set()).add(int(lap))
    assert laps == {"train": {2}, "test": set(range(3, 13))}, laps  # lap 1 (practice) discarded


def test_policy_has_two_outputs(clone: tuple[Path, str]) -> None:
    work, _ = clone
    manifest = json.loads((work / "models/assist-policy/manifest.json").read_text())
    assert manifest["target"]["names"] == ["assist_lin", "assist_ang"]
    assert manifest["protocol"]["name"] == "one-shot-2016" and manifest["protocol"]["rate_hz"] == 20.0
    assert manifest["features"]["n_features"] == 20
    assert set(manifest["limits"]) == {"assist_lin", "assist_ang"}


def test_sweep_has_the_reference_cell(clone: tuple[Path, str]) -> None:
    work, _ = clone
    table = json.loads((work / "reports/sweep/table.json").read_text())
    cells = {r["cell"]: r for r in table["rows"]}
    assert set(cells) == {"FullScan__Ridge", "FullScan__GP-SE-ARD"}
    assert all(r["status"] == "ok" for r in cells.values()), cells
    report = json.loads((work / "reports/report.json").read_text())
    assert report["baseline_cell"] == "FullScan__GP-SE-ARD"


def test_closed_loop_drives_the_test_laps(clone: tuple[Path, str]) -> None:
    from ladpipe.sim.table2 import lap_table

    work, _ = clone
    runs = yaml.safe_load((work / "data/closed_loop/sessions.yaml").read_text())["sessions"]
    ids = {s["id"] for s in runs}
    assert ids == {f"lap-{i:02d}{c}" for i in range(3, 13) for c in ("", "-nohelp", "-policy")}
    rows = lap_table(work / "data/closed_loop/sessions.yaml")
    assert [r["lap"] for r in rows] == list(range(3, 13))
    assert all(r["policy_n"] == r["nohelp_n"] == r["demonstrator_n"] == 1 for r in rows)
    finished = [r for r in rows if r["policy_finished"]]
    assert len(finished) >= 5, rows
    policy = [s for s in runs if s["id"].endswith("-policy")]
    assert all(s["sim"]["policy_rate_hz"] == 20.0 for s in policy)
    ticks = sum(s["sim"]["policy_ticks"] for s in policy)
    assert sum(s["sim"]["fallbacks"] for s in policy) < 0.2 * ticks


def test_report_has_the_per_lap_nrmse_table(clone: tuple[Path, str]) -> None:
    work, _ = clone
    md = (work / "reports/site/report.md").read_text()
    section = md.split("## Normalised RMSE per test lap", 1)[1].split("\n## ", 1)[0]
    header = next(line for line in section.splitlines() if line.startswith("| lap"))
    assert "assist_lin" in header and "assist_ang" in header, header
    rows = [line.split("|")[1:-1] for line in section.splitlines() if line.startswith("| ") and line[2:3].isdigit()]
    assert [int(r[0]) for r in rows] == list(range(3, 13)), "the ten estimation laps, no practice or training lap"
    values = np.array([[float(v) for v in r[1:]] for r in rows])
    assert values.shape[1] == 4 and np.all((values > 0) & (values < 0.5)), values
    assert (work / "reports/site/fig4_assist_lin.png").exists() and (work / "reports/site/fig4_assist_ang.png").exists()
