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
import yaml

from ladpipe import ingest, sim
from ladpipe.dataset import build_dataset
from ladpipe.protocol import PIPELINES_DIR, Alignment, Protocol, load_protocol
from ladpipe.sim.config import DemonstratorConfig
from ladpipe.sync import sync_all

SESSIONS = ["train-A", "train-B"]


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("align")
    manifest = sim.simulate_experiment(root / "raw", minutes=1.0, seed=5, plots=False, sessions=SESSIONS)
    ingest.ingest_inputs([manifest], root / "ingested", strict=True, msg_dirs=[], progress=False)
    doc = yaml.safe_load((PIPELINES_DIR / "generalisation-2019.yaml").read_text())
    doc["split"] = {"key": "course", "train": ["A"], "test": ["B"], "exclude_roles": ["practice"]}
    (root / "proto.yaml").write_text(yaml.safe_dump(doc))
    truth = {s["id"]: s["sim"] for s in yaml.safe_load(manifest.read_text())["sessions"]}
    return {"root": root, "protocol": load_protocol(root / "proto.yaml"), "truth": truth}


def _build(logs: dict[str, Any], protocol: Protocol, name: str) -> Path:
    root = logs["root"]
    sync_all(root / "ingested", root / f"synced-{name}", protocol)
    return build_dataset(root / f"synced-{name}", root / f"dataset-{name}", protocol, help_weight=2.0)


def _truth_rmse(dataset: Path, split: str) -> float:
    info = json.loads((dataset / "info.json").read_text())
    df = pl.read_parquet(dataset / info["data_file"]).filter(pl.col("split") == split)
    f = sim.demonstrator_function(
        np.stack(df["scan"].to_numpy()), df["gaze_yaw"].to_numpy(), df["user_ang"].to_numpy(), DemonstratorConfig()
    )
    return float(np.sqrt(np.mean((f - df["assist_ang"].to_numpy()) ** 2)))


@pytest.fixture(scope="module")
def aligned(logs: dict[str, Any]) -> Path:
    return _build(logs, logs["protocol"], "auto")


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
        r = _truth_rmse(aligned, split)
        assert r <= 1.3 * noise, (split, r)
        assert info["floor"]["truth_rmse"][split] == pytest.approx(r, rel=1e-9)
    assert info["floor"]["noise_std"]["test"] == pytest.approx(noise)


def test_without_the_delay_the_truth_test_fails(logs: dict[str, Any]) -> None:
    same_tick = replace(logs["protocol"], alignment=Alignment(delay_ms=0.0))
    dataset = _build(logs, same_tick, "zero")
    assert _truth_rmse(dataset, "test") > 2.0 * logs["truth"]["train-B"]["noise_std"]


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
