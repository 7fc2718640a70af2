"""The truth test on simulated sessions: with causal, delay-aligned samples the simulator's true function scores
at the noise; without the delay it does not (so this test can fail); no feature comes from after its tick."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pytest

from ladpipe.protocol import Alignment, load_protocol
from tests.helpers.pipeline import simulate_and_ingest, sync_and_build, truth_rmse, write_a_b_protocol

SESSIONS = ["train-A", "train-B"]


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    run = simulate_and_ingest(tmp_path_factory.mktemp("align"), minutes=1.0, seed=5, sessions=SESSIONS)
    return {"root": run.root, "protocol": load_protocol(write_a_b_protocol(run.root)), "truth": run.truth}


@pytest.fixture(scope="module")
def aligned(logs: dict[str, Any]) -> Path:
    return sync_and_build(logs["root"], logs["protocol"], "auto")


def test_estimated_delay_matches_the_simulated_demonstrator(aligned: Path, logs: dict[str, Any]) -> None:
    info = json.loads((aligned / "info.json").read_text())
    truth = logs["truth"]["train-A"]
    true_ms = 1e3 * (truth["demonstrator_delay_s"] + truth["assist_latency_s"])
    pooled = info["alignment"]["demonstrators"]["D1"]
    assert pooled["sessions"] == ["train-A"]  # estimated on the training course only
    assert pooled["varying"]["chosen"] == "steady"  # a steady demonstrator keeps one delay
    assert abs(pooled["delay_ms"] - true_ms) <= 5.0
    lo, hi = pooled["ci_ms"]
    assert lo - 2.0 <= true_ms <= hi + 2.0
    for name in SESSIONS:
        rec = info["alignment"]["sessions"][name]
        assert rec["delay_ms"] == pooled["delay_ms"]  # the test course gets the training courses' estimate
        assert "trajectory" not in rec
        assert rec["truth_ms"] == pytest.approx(true_ms)
        curve = rec["estimate"]["curve"]
        assert len(curve["delay_ms"]) == len(curve["rmse"]) == 61
        assert min(curve["rmse"]) < curve["rmse"][0]  # the same-tick pairing explains the command worse


def test_truth_scores_at_the_noise_floor(aligned: Path, logs: dict[str, Any]) -> None:
    info = json.loads((aligned / "info.json").read_text())
    noise = logs["truth"]["train-B"]["noise_std"]
    for split in ("train", "test"):
        r = truth_rmse(aligned, split)
        assert r <= 1.3 * noise, (split, r)
        assert info["floor"]["truth_rmse"][split] == pytest.approx(r, rel=1e-9)
    assert info["floor"]["noise_std"]["test"] == pytest.approx(noise)


def test_without_the_delay_the_truth_test_fails(logs: dict[str, Any]) -> None:
    same_tick = replace(logs["protocol"], alignment=Alignment(delay_ms=0.0))
    dataset = sync_and_build(logs["root"], same_tick, "zero")
    assert truth_rmse(dataset, "test") > 2.0 * logs["truth"]["train-B"]["noise_std"]


def test_no_feature_comes_from_after_its_tick(aligned: Path, logs: dict[str, Any]) -> None:
    for name in SESSIONS:
        df = pl.read_parquet(logs["root"] / "synced-auto" / f"{name}.parquet")
        t, ft = df["t_ns"].to_numpy(), df["features_t_ns"].to_numpy()
        assert np.all(ft <= t)
        for role in ("scans", "gaze", "user_cmd", "joint_cmd", "odom", "assist_cmd", "help"):
            age = df[f"age_{role}_ns"].drop_nulls().to_numpy()
            assert age.size and np.all(age >= 0), role
        # the driver's command in a row was logged at or before the features' time, so before the tick
        user_logged = ft - df["age_user_cmd_ns"].to_numpy()
        assert np.all(user_logged <= t - 200_000_000)
