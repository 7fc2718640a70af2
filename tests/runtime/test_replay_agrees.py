"""The chair agrees with the lab: on a simulated experiment (simulate -> ingest -> sync -> dataset -> a shipped
policy), replaying the test session scores the policy as the lab scores it on that session's dataset rows, the
chair's feature vector at each instant training sampled equals training's, and every gaze decision the chair
makes equals the dataset filter's."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import polars as pl
import pytest

from ladpipe.artifacts.train import train_and_export
from ladpipe.dataset import load_dataset
from ladpipe.dataset.build import feature_spec
from ladpipe.dataset.filters import GAZE_REASONS, drop_reasons
from ladpipe.learn.config import SweepParams
from ladpipe.learn.sweep import sweep_dataset
from ladpipe.replay import observe_at, replay_log
from ladpipe.runtime.features import feature_matrix
from ladpipe.runtime.policy import AssistPolicy
from ladpipe.sync.plan import compile_plan
from tests.helpers.paths import REPO
from tests.helpers.pipeline import simulated_dataset

TEST = "test-C-track1-help"
SESSIONS = ["train-A", "train-B", TEST]
PARAMS = SweepParams(trials=2, startup_trials=2, bootstrap=20, baseline_reducer="SubSamp16", baseline_model="Ridge")

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    exp = simulated_dataset(tmp_path_factory.mktemp("agree"), minutes=1.0, seed=11, sessions=SESSIONS,
                            protocol="generalisation-2019")
    root, protocol, dataset = exp.root, exp.protocol, exp.dataset
    sweep_dataset(load_dataset(dataset), root / "sweep", PARAMS, ["SubSamp16"], ["Ridge"], jobs=1, progress=False)
    policy = train_and_export(dataset, root / "policy", params_path=REPO / "params.yaml", sweep_dir=root / "sweep")
    return {"root": root, "protocol": protocol, "dataset": dataset, "policy": policy,
            "log": next((root / "raw").glob(f"{TEST}.*")), "synced": root / "synced" / f"{TEST}.parquet"}


def test_replay_scores_the_test_session_as_the_lab_does(lab: dict[str, Any]) -> None:
    """The shipped policy on the session's dataset rows (the sweep's pairing) against replay's headline: the
    model's output at each tick against the demonstrator's command in reaction to it."""
    policy = AssistPolicy.load(lab["policy"], allow_unsigned=True)
    ds = load_dataset(lab["dataset"])
    rows = ds.session == TEST
    mean, _ = policy.predict_features(ds.X[rows])
    lab_rmse = float(np.sqrt(np.mean((mean[:, 0] - ds.y.reshape(len(ds.y), -1)[rows, 0]) ** 2)))
    sweep = json.loads((lab["root"] / "sweep" / "metrics.json").read_text())
    assert sweep["selected"]["test_rmse_by_session"][TEST] == pytest.approx(lab_rmse, rel=1e-6)
    result = replay_log(lab["policy"], lab["log"], allow_unsigned=True)
    delay = ds.info["alignment"]["demonstrators"]["D1"]["delay_ms"]
    assert result["reference"]["delay_ms"] == delay and result["reference"]["demonstrator"] == "D1"
    chair = result["rmse"]["assist_ang"]
    same_tick = result["rmse_same_tick"]["assist_ang"]
    print(f"lab {lab_rmse:.4f} on {int(rows.sum())} rows; replay in reaction {chair['model']:.4f} "
          f"({chair['n_model']} ticks), exactly in reaction {chair['exact']:.4f} ({chair['n_exact']} ticks), "
          f"same tick {same_tick['model']:.4f}; delay {delay} ms")
    assert chair["n_exact"] > 0.3 * chair["n_model"]
    assert chair["exact"] == pytest.approx(lab_rmse, rel=0.10)
    assert chair["model"] == pytest.approx(lab_rmse, rel=0.10)
    assert same_tick["model"] > 1.2 * chair["model"]  # the same-tick pairing misses the reaction delay


def test_the_chair_builds_trainings_features_and_gaze_decisions(lab: dict[str, Any]) -> None:
    """At every tick's feature time of the synced test session, the chair's observation (replaying the log)
    gives the feature vector training built from the synced row, to 1e-12, and falls back for gaze exactly
    where the dataset's filter drops the row for gaze."""
    policy = AssistPolicy.load(lab["policy"], allow_unsigned=True)
    protocol = lab["protocol"]
    synced = pl.read_parquet(lab["synced"])
    plan = compile_plan(protocol)
    reasons = drop_reasons(synced, plan, ["scan", "gaze_yaw", "user_lin", "user_ang"]).to_list()
    times = synced.get_column("features_t_ns").to_list()
    order = np.argsort(times, kind="stable")
    observations = observe_at(policy, lab["log"], [times[i] for i in order])
    obs_at = {int(i): o for i, o in zip(order, observations, strict=True)}
    spec = feature_spec(protocol)
    compared = gaze_checked = 0
    worst = 0.0
    for i in range(synced.height):
        obs = obs_at[i]
        gaze = policy.gaze(obs)
        chair_drops_gaze = isinstance(gaze, str)
        lab_drops_gaze = reasons[i] in GAZE_REASONS
        assert chair_drops_gaze == lab_drops_gaze, (i, gaze, reasons[i])
        gaze_checked += 1
        if reasons[i] is not None:
            continue
        chair = policy.features(obs)
        assert not isinstance(chair, str), (i, chair)
        row = synced.row(i, named=True)
        lab_x = feature_matrix(np.asarray(row["scan"], dtype=np.float32)[None, :],
                               {k: np.array([row[k]]) for k in spec.scalars}, spec)[0]
        worst = max(worst, float(np.max(np.abs(chair - lab_x))))
        compared += 1
    print(f"{compared} feature vectors compared (max |diff| {worst:.3g}), {gaze_checked} gaze decisions")
    assert compared > 100 and worst <= 1e-12
