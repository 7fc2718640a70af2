"""Simulated sessions (simulate -> ingest -> sync -> dataset): scan geometry and shares against sim truth."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import polars as pl
import pytest

from ladpipe import sim
from ladpipe.dataset import load_dataset
from ladpipe.runtime.features import bin_angles
from tests.helpers.pipeline import simulated_dataset

SESSIONS = ["train-A", "train-B"]


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    # trained on A, tested on B, so two short sessions make a whole dataset
    exp = simulated_dataset(tmp_path_factory.mktemp("sim"), minutes=0.5, seed=3, sessions=SESSIONS)
    return {"root": exp.root, "dataset": exp.dataset, "truth": exp.truth}


@pytest.mark.parametrize("session", SESSIONS)
def test_merged_scan_agrees_with_ground_truth(run: dict[str, Any], session: str) -> None:
    df = pl.read_parquet(run["root"] / "synced" / f"{session}.parquet").gather_every(3)
    course = sim.load_course(str(df["course"][0]))
    scan = np.stack(df["scan"].to_numpy()).astype(np.float64)
    x, y, yaw = (df[k].to_numpy()[:, None, None] for k in ("x", "y", "yaw"))
    width = 2 * np.pi / 360
    rays = yaw + bin_angles(360)[None, :, None] + np.linspace(-width / 2, width / 2, 5)[None, None, :]
    truth = course.ray_cast(x, y, rays).min(axis=2)  # nearest obstacle anywhere in each bin
    seen = (scan > 0) & (truth < 5.0)
    assert seen.sum() > 0.5 * (truth < 5.0).sum()
    err = np.abs(1.0 / scan[seen] - truth[seen])
    assert np.median(err) < 0.04
    assert np.percentile(err, 90) < 0.15


def test_dataset_gaze_and_help_shares_match_the_simulator(run: dict[str, Any]) -> None:
    quality = json.loads((run["dataset"] / "quality.json").read_text())
    for session in SESSIONS:
        q, truth = quality["sessions"][session], run["truth"][session]
        assert q["gaze_failure_share"] == pytest.approx(truth["gaze_failure_share"], abs=0.04)
        assert q["sync"]["help_share"] == pytest.approx(truth["help_share"], abs=0.03)
    ds = load_dataset(run["dataset"])
    assert set(ds.split) == {"train", "test"}
    assert ds.info["noise_floor"]["rmse_train"] == pytest.approx(run["truth"]["train-A"]["noise_std"])


def test_remote_clock_offset_matches_the_simulator(run: dict[str, Any]) -> None:
    diag = json.loads((run["root"] / "synced" / "train-A.sync.json").read_text())
    fit = diag["clock_offsets"]["/assist/cmd_vel"]
    truth = run["truth"]["train-A"]
    assert fit["clock_drift_ppm"] == pytest.approx(truth["clock_drift_ppm"], abs=1.0)
    expected = (truth["clock_offset_s"] - truth["assist_latency_s"]) * 1e9
    assert fit["clock_offset_ns"] == pytest.approx(expected, abs=2e6)
