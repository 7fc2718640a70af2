"""The truth test on a simulated demonstrator whose delay wanders within each session: sync follows it (each
session's own path, the test course's too), the true function scores at the noise on the rows, and the path
is within 20 ms RMS of the truth; the steady delay would not do (so this test can fail)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pytest

from ladpipe.dataset import load_dataset
from ladpipe.learn.cell import evaluate_cell
from ladpipe.learn.config import SweepParams
from ladpipe.protocol import Alignment
from ladpipe.sim.reaction import delay_at
from ladpipe.sync.alignment import DelayCurve, DelayInputs, DelayPath, path_curve
from ladpipe.sync.varying import Smoothing, _path_index, _viterbi
from tests.helpers.pipeline import sync_and_build, truth_rmse, wandering_pipeline

SESSIONS = ["train-A", "train-B"]
SWING_S = 0.1


@pytest.fixture(scope="module")
def wandering(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return wandering_pipeline(tmp_path_factory.mktemp("wander"), seed=5, swing_s=SWING_S)


def _path_error_ms(info: dict[str, Any], name: str) -> float:
    """RMS (ms) of the session's estimated path against the simulator's truth at its knots."""
    path = info["alignment"]["sessions"][name]["trajectory"]
    return float(np.sqrt(np.mean((np.asarray(path["delay_ms"]) - np.asarray(path["truth_ms"])) ** 2)))


def test_sessions_yaml_records_the_wandering_delay(wandering: dict[str, Any]) -> None:
    for name in SESSIONS:
        w = wandering["truth"][name]["demonstrator_delay_wander"]
        assert w["swing_s"] == SWING_S and w["mean_s"] == wandering["truth"][name]["demonstrator_delay_s"]
        d = delay_at(w, w["start_ns"] + np.arange(0, 180, 0.1) * 1e9)
        assert d.min() >= 0.28 - SWING_S - 1e-12 and d.max() <= 0.28 + SWING_S + 1e-12
        assert d.max() - d.min() >= 0.08 * 2  # the swing the issue asks for, both ways


def test_each_session_follows_its_own_path(wandering: dict[str, Any]) -> None:
    info = json.loads((wandering["dataset"] / "info.json").read_text())
    choice = info["alignment"]["demonstrators"]["D1"]["varying"]
    assert choice["chosen"] == "varying" and choice["z"] > 2.0
    for name in SESSIONS:  # train-B is the test course: its path is its own, from its own rows
        sim_truth = wandering["truth"][name]
        path = info["alignment"]["sessions"][name]["trajectory"]
        link = sim_truth["assist_latency_s"]
        knots = np.asarray(path["t_ns"], dtype=np.int64)
        truth_ms = 1e3 * (delay_at(sim_truth["demonstrator_delay_wander"], knots - round(link * 1e9)) + link)
        est = np.asarray(path["delay_ms"])
        assert path["truth_ms"] == pytest.approx(truth_ms, abs=0.06)
        assert _path_error_ms(info, name) <= 20.0, name
        lo, hi = (np.asarray(b) for b in path["band_ms"])
        assert np.all(lo <= est + 0.1) and np.all(est <= hi + 0.1)
        steady = info["alignment"]["demonstrators"]["D1"]["delay_ms"]
        assert float(np.sqrt(np.mean((steady - truth_ms) ** 2))) > 40.0  # one delay would miss by far more


def test_truth_scores_at_the_noise_floor_along_the_paths(wandering: dict[str, Any]) -> None:
    info = json.loads((wandering["dataset"] / "info.json").read_text())
    noise = wandering["truth"]["train-B"]["noise_std"]
    for split in ("train", "test"):
        r = truth_rmse(wandering["dataset"], split)
        assert r <= 1.3 * noise, (split, r)
        assert info["floor"]["truth_rmse"][split] == pytest.approx(r, rel=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize(("seed", "swing_s"), [(1, 0.08), (2, 0.1), (3, 0.08), (3, 0.1), (7, 0.1)])
def test_other_seeds_follow_the_path_and_score_at_the_floor(tmp_path: Path, seed: int, swing_s: float) -> None:
    """The targets on more than one draw of the courses and the delay's phases (seed 5 is the module's): the
    seeds where per-candidate fits alone strayed 22-60 ms RMS (benchmarks/results/wandering_delay.md), and seed 3 at
    0.1 s, whose test course scored 1.348x before the fits along the path used every message."""
    run = wandering_pipeline(tmp_path, seed=seed, swing_s=swing_s)
    info = json.loads((run["dataset"] / "info.json").read_text())
    assert info["alignment"]["demonstrators"]["D1"]["varying"]["chosen"] == "varying"
    for name in SESSIONS:
        assert _path_error_ms(info, name) <= 20.0, name
    noise = run["truth"]["train-B"]["noise_std"]
    for split in ("train", "test"):
        assert truth_rmse(run["dataset"], split) <= 1.3 * noise, split


@pytest.mark.slow
def test_a_steady_demonstrator_keeps_one_delay_where_per_candidate_fits_wander(tmp_path: Path) -> None:
    """Seed 1's steady demonstrator: under per-candidate fits a path wins the held-out chunks (the basis misfits
    differently along the course); fitted along that path it no longer does, so one delay is kept."""
    run = wandering_pipeline(tmp_path, seed=1, swing_s=0.0)
    info = json.loads((run["dataset"] / "info.json").read_text())
    choice = info["alignment"]["demonstrators"]["D1"]["varying"]
    assert choice["per_candidate_fits"]["chosen"] == "varying" and choice["chosen"] == "steady"
    steady = info["alignment"]["demonstrators"]["D1"]["delay_ms"]
    for name in SESSIONS:
        entry = info["alignment"]["sessions"][name]
        assert "trajectory" not in entry and entry["delay_ms"] == steady


def test_one_steady_delay_fails_the_truth_test(wandering: dict[str, Any]) -> None:
    root = wandering["root"]
    steady_ms = json.loads((wandering["dataset"] / "info.json").read_text())["alignment"]["demonstrators"]["D1"]
    fixed = dataclasses.replace(wandering["protocol"], alignment=Alignment(delay_ms=steady_ms["delay_ms"]))
    dataset = sync_and_build(root, fixed, "steady")
    assert truth_rmse(dataset, "test") > 1.3 * wandering["truth"]["train-B"]["noise_std"]


def test_the_test_rows_with_the_training_delay_are_scored_beside(wandering: dict[str, Any]) -> None:
    """The test course paired with the training courses' steady delay is a second table, scored by the same
    fitted cell (never fitted on): its RMSE is on record and higher than along the session's own path."""
    info = json.loads((wandering["dataset"] / "info.json").read_text())
    entry = info["alignment"]["test_with_training_delay"]
    assert entry["sessions"] == ["train-B"]
    ds = load_dataset(wandering["dataset"])
    steady = ds.test_training_delay
    assert steady is not None and steady.X.shape[0] == entry["rows"] and set(steady.split) == {"test"}
    synced = pl.read_parquet(wandering["root"] / "synced" / "training-delay" / "train-B.parquet")
    lag = synced["t_ns"].to_numpy() - synced["features_t_ns"].to_numpy()
    delay_ns = round(info["alignment"]["demonstrators"]["D1"]["delay_ms"] * 1e6)
    assert np.all(lag >= delay_ns) and np.median(lag) < delay_ns + 20_000_000  # one delay: the training one
    params = SweepParams(trials=2, startup_trials=2, bootstrap=20, loco=False)
    metrics = evaluate_cell(ds, "SubSamp16", "Ridge", params)["metrics"]
    print(f"SubSamp16 x Ridge test RMSE along the paths {metrics['test_rmse']:.4f}, with the training delay "
          f"{metrics['test_rmse_training_delay']:.4f}")
    assert metrics["test_rmse_training_delay"] > metrics["test_rmse"]


def test_no_feature_comes_from_after_its_tick_along_a_path(wandering: dict[str, Any]) -> None:
    for name in SESSIONS:
        df = pl.read_parquet(wandering["root"] / "synced" / f"{name}.parquet")
        t, ft = df["t_ns"].to_numpy(), df["features_t_ns"].to_numpy()
        assert np.all(ft <= t - 150_000_000)  # at least the smallest delay before the tick
        lag = t - ft
        assert lag.max() - lag.min() >= 150_000_000  # the pairing moves with the demonstrator's delay


def test_the_path_tracks_a_moving_minimum_and_stays_put_on_a_flat_one() -> None:
    delays = np.arange(0, 610, 10, dtype=np.float64)
    t = np.arange(0, 60_000_000_000, 40_000_000, dtype=np.int64)
    true = 300 + 80 * np.sin(2 * np.pi * t / 30e9)
    sq = 0.01 + 1e-5 * (delays[None, :] - true[:, None]) ** 2
    curve = DelayCurve(delays, np.zeros((1, delays.size)), np.ones(1), t, sq)
    index = _path_index(curve, np.ones(t.size), Smoothing(0.5, 0.1))
    knots_ms = np.interp(index, np.arange(delays.size), delays)
    knot_t = (np.arange(index.size) + 0.5) * 0.5e9
    assert np.sqrt(np.mean((knots_ms - (300 + 80 * np.sin(2 * np.pi * knot_t / 30e9))) ** 2)) < 10.0
    flat = np.full((20, 7), 1.0)
    flat[:, 3] = 0.5
    assert _viterbi(flat, 0.1, 2).tolist() == [3] * 20


def _reacting(seconds: float, mean_ms: float, swing_ms: float, period_s: float) -> tuple[DelayInputs, Any]:
    """One scalar input (AR(1) at 50 Hz) and a command at 25 Hz that is its tanh as of a delay wandering
    ``swing_ms`` about ``mean_ms``, plus noise; and that delay (ms) as a function of log time (ns)."""
    rng = np.random.default_rng(0)
    t = np.arange(0, round(seconds * 1e9), 20_000_000, dtype=np.int64)
    u = np.zeros(t.size)
    for i in range(1, t.size):
        u[i] = 0.97 * u[i - 1] + rng.normal(0.0, 0.25)

    def truth(at: Any) -> Any:
        return mean_ms + swing_ms * np.sin(2 * np.pi * np.asarray(at, dtype=np.float64) / (period_s * 1e9))

    cmd_t = t[::2]
    seen = np.searchsorted(t, cmd_t - np.rint(truth(cmd_t) * 1e6).astype(np.int64), side="right") - 1
    y = np.tanh(u[np.maximum(seen, 0)]) + rng.normal(0.0, 0.05, cmd_t.size)
    return DelayInputs(cmd_t, y[:, None], {"u": (t, u, 100_000_000)}, {}, []), truth


def test_one_fit_along_a_path_finds_the_delay_far_from_it() -> None:
    """Fitted along a path 100 ms off the truth everywhere, the rows' errors are still least at their own
    delay: the path from that curve is within 10 ms RMS of the truth (no refit within a window about the
    path could move that far), and the curve's rows are those of the session."""
    inputs, truth = _reacting(60.0, 300.0, 80.0, 20.0)
    delays = [i * 10_000_000 for i in range(61)]
    knots = np.arange(0, 60_000_000_000, 500_000_000, dtype=np.int64)
    off = DelayPath(knots, (truth(knots) + 100.0) * 1e6)
    curve = path_curve(inputs, delays, off)
    assert curve is not None and curve.row_t is not None and curve.row_sq is not None
    assert curve.row_sq.shape == (curve.row_t.size, len(delays))
    assert curve.sse.shape == (10, 1) and curve.sse.sum() > curve.row_sq.min(axis=1).sum()  # the path's own error
    index = _path_index(curve, np.ones(curve.row_t.size), Smoothing(0.5, 0.01))
    est = np.interp(index, np.arange(len(delays)), curve.delays_ms)
    at = curve.row_t[0] + (np.arange(index.size) + 0.5) * 500_000_000
    assert float(np.sqrt(np.mean((est - truth(at)) ** 2))) < 10.0
    assert path_curve(dataclasses.replace(inputs, target_t=inputs.target_t[:30], target=inputs.target[:30]),
                      delays, off) is None  # too few rows to cross-validate
