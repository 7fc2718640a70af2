"""The 2016 closed loop: a learned two-output policy on the assistant's device in the haptic negotiation."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ladpipe.errors import UsageError
from ladpipe.sessions import Session, read_sessions
from ladpipe.sim import SimConfig, simulate_experiment, table2
from ladpipe.sim.experiment import plan_one_shot
from ladpipe.sim.one_shot import one_shot_config
from ladpipe.sim.table2 import lap_table
from tests.helpers.simlog import read_log

LAP = "lap-03"
RUN = [f"{LAP}-nohelp", f"{LAP}-policy"]


def _one_shot_meta(n_train: int) -> dict[str, Any]:
    from ladpipe.artifacts.example import example_scanners
    from ladpipe.artifacts.train import policy_meta
    from ladpipe.protocol import load_protocol
    from ladpipe.runtime.features import FeatureSpec

    protocol = load_protocol("one-shot-2016")
    spec = FeatureSpec.from_features(protocol.features, beams=protocol.scan_beams, directions=15)
    scanners = [
        {"topic": t, "frame_id": f"scanner_{t.removeprefix('/scan_')}", **vars(g)}
        for t, g in zip(protocol.scan_topics, example_scanners(), strict=True)
    ]
    return policy_meta(
        name="assist-policy", version="0.1.0", protocol=protocol, spec=spec, scanners=scanners,
        limits={"assist_lin": [-0.2, 0.8], "assist_ang": [-1.0, 1.0]},
        reducer={"name": "FullScan", "params": {}}, model={"name": "Ridge", "params": {}},
        dataset={"hash": None, "n_train": n_train}, split={"key": "lap", "train": [2], "test": list(range(3, 13))},
        metrics={"per_lap": {}}, source_time="2016-01-01T00:00:00Z",
    )


def _export(out: Path, *, always_fallback: bool) -> Path:
    """A Ridge policy on the 20 one-shot features that pushes the pace (0.7 m/s) and follows the user's turns."""
    from sklearn.linear_model import Ridge
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import StandardScaler

    from ladpipe.artifacts.export import export_policy
    from ladpipe.learn.reducers import FullScan

    rng = np.random.default_rng(0)
    n = 300
    scan = rng.uniform(0.0, 2.0, size=(n, 15))
    joint = rng.uniform([0.0, -0.8], [0.7, 0.8], size=(n, 2))
    min_range = rng.uniform(0.3, 3.0, size=(n, 1))
    user = rng.uniform([0.0, -0.4], [0.3, 0.4], size=(n, 2))  # HIP 1: half the user's wish when alone
    X = np.hstack([scan, joint, min_range, user])
    y = np.column_stack([0.7 + 0.01 * rng.normal(size=n), 2.0 * user[:, 1]])
    pipe = Pipeline([("reduce", FullScan(n_scan=15)), ("scale", StandardScaler()), ("model", Ridge(alpha=1e-3))])
    pipe.fit(X, y)
    meta = copy.deepcopy(_one_shot_meta(n))
    if always_fallback:  # every staggered scan is "stale" at a tick: the runtime never assists
        next(st for st in meta["sampling"]["streams"] if st["role"] == "scans")["max_age_ns"] = 0
    return export_policy(pipe, out, meta=meta, probe=X[:8])


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("one-shot-artifacts")
    return {"pace": _export(root / "pace", always_fallback=False),
            "fallback": _export(root / "fallback", always_fallback=True)}


def _run(out: Path, artifact: Path) -> dict[str, Session]:
    simulate_experiment(out, seed=3, protocol="one-shot-2016", policy=artifact, repeats=1, sessions=RUN,
                        plots=False)
    return {s.id: s for s in read_sessions(out / "sessions.yaml")}


@pytest.fixture(scope="module")
def loop(artifacts: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Session]]:
    out = tmp_path_factory.mktemp("one-shot-loop")
    return out, _run(out, artifacts["pace"])


def test_plan_adds_nohelp_and_policy_runs_of_every_test_lap() -> None:
    plan = plan_one_shot(0, one_shot_config(SimConfig()), repeats=2, policy=True)
    ids = [p.spec.id for p in plan]
    assert ids[:12] == [f"lap-{i:02d}" for i in range(1, 13)]
    assert {"lap-03-r2", "lap-12-nohelp", "lap-12-policy", "lap-12-policy-r2"} <= set(ids)
    assert len(ids) == 12 + 10 + 2 * 2 * 10
    extra = plan[12:]
    assert {p.role for p in extra} == {"test"} and all(p.lap is not None and p.lap >= 3 for p in extra)
    starts = [p.spec.start_ns for p in plan]
    assert starts == sorted(starts) and len(set(starts)) == len(starts)
    by_id = {p.spec.id: p for p in plan}
    assert (by_id["lap-05-policy-r2"].lap, by_id["lap-05-policy-r2"].spec.repeat) == (5, 1)
    assert by_id["lap-05-policy"].condition == "policy" and by_id["lap-05-nohelp"].condition == "nohelp"


def test_policy_lap_is_recorded_like_the_2019_loop(loop: tuple[Path, dict[str, Session]]) -> None:
    out, runs = loop
    pol = runs[f"{LAP}-policy"]
    truth = pol.extra["sim"]
    assert (pol.role, pol.demonstrator, pol.lap, pol.track) == ("test", "policy", 3, "loop")
    assert truth["condition"] == "policy" and truth["policy"]["name"] == "assist-policy"
    assert truth["policy_rate_hz"] == 20.0
    assert truth["fallbacks"] < 0.05 * truth["policy_ticks"], truth["fallback_reasons"]
    log = read_log(out / f"{LAP}-policy.mcap")
    assert "/assist/cmd_vel" not in log and "/gaze" not in log and "/help_button" not in log
    cmds = np.array([(m.twist.linear.x, m.twist.angular.z) for _, m in log["/policy/cmd_vel"]])
    assert len(cmds) == truth["policy_ticks"]
    assert np.median(cmds[:, 0]) == pytest.approx(0.7, abs=0.05), "the pace the policy was trained to push"


def test_policy_pushing_the_pace_finishes_the_lap_sooner(loop: tuple[Path, dict[str, Session]]) -> None:
    _, runs = loop
    alone, helped = runs[f"{LAP}-nohelp"].extra["sim"], runs[f"{LAP}-policy"].extra["sim"]
    assert alone["finished"] and helped["finished"]
    assert helped["completion_s"] < 0.95 * alone["completion_s"]
    # The pushed pace reaches the wheels: the joint command runs faster than the user alone makes it.
    assert helped["assist_engaged_share"] > 0.9 and alone["assist_engaged_share"] == 0.0


def test_never_assisting_policy_reproduces_the_no_help_lap(artifacts: dict[str, Path], tmp_path: Path) -> None:
    runs = _run(tmp_path, artifacts["fallback"])
    alone, pol = runs[f"{LAP}-nohelp"].extra["sim"], runs[f"{LAP}-policy"].extra["sim"]
    assert pol["fallbacks"] == pol["policy_ticks"] > 0
    reasons = pol["fallback_reasons"]
    assert set(reasons) <= {"scan # stale", "scan # missing"} and reasons["scan # stale"] > 0.9 * pol["fallbacks"]
    assert pol["assist_engaged_share"] == 0.0
    a, b = read_log(tmp_path / f"{LAP}-nohelp.mcap"), read_log(tmp_path / f"{LAP}-policy.mcap")
    assert [m.pose.pose.position.x for _, m in a["/odom"]] == [m.pose.pose.position.x for _, m in b["/odom"]]
    assert (pol["duration_s"], pol["finished"]) == (alone["duration_s"], alone["finished"])


def test_table2_and_lap_table_summarise_the_conditions(loop: tuple[Path, dict[str, Session]]) -> None:
    out, runs = loop
    (row,) = table2(out / "sessions.yaml")
    assert row["track"] == "loop" and (row["nohelp_n"], row["policy_n"], row["demonstrator_n"]) == (1, 1, 0)
    assert row["improvement_policy"] == pytest.approx(
        1 - runs[f"{LAP}-policy"].extra["sim"]["completion_s"] / runs[f"{LAP}-nohelp"].extra["sim"]["completion_s"]
    )
    (lap,) = lap_table(out / "sessions.yaml")
    assert lap["lap"] == 3 and lap["policy_times_s"] == [runs[f"{LAP}-policy"].extra["sim"]["completion_s"]]
    assert lap["nohelp_mean_s"] == runs[f"{LAP}-nohelp"].extra["sim"]["completion_s"]
    assert lap["demonstrator_n"] == 0 and lap["demonstrator_mean_s"] is None


def test_a_policy_of_the_other_protocol_is_refused(artifacts: dict[str, Path], tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="trained on the one-shot-2016 protocol"):
        simulate_experiment(tmp_path, protocol="generalisation-2019", policy=artifacts["pace"], plots=False,
                            sessions=["test-C-track1-policy"])
