"""The runtime: numpy only, raw observations through the shared feature code, safe fallbacks and clamping."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ladpipe.runtime import AssistPolicy, Command, Gaze, Observation, Scan

T = 10_000_000_000


def test_import_loads_no_heavy_library() -> None:
    code = (
        "import sys, ladpipe.runtime, ladpipe.runtime.held, ladpipe.replay; "
        "heavy = [m for m in ('torch', 'sklearn', 'polars', 'pyarrow', 'scipy', 'mcap', 'rosbags') "
        "if m in sys.modules]; print(heavy); sys.exit(1 if heavy else 0)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stdout + done.stderr


def _obs(problem: dict[str, Any], i: int, **changes: Any) -> Observation:
    scans = [Scan(r[i], stamp_ns=T - 50_000_000) for r in problem["ranges"]]
    obs = Observation(
        scans=scans,
        gaze=Gaze(float(problem["gaze"][i]), True, 0.9, T - 20_000_000),
        user=Command(float(problem["user_lin"][i]), float(problem["user_ang"][i]), T - 10_000_000),
        t_ns=T,
    )
    return dataclasses.replace(obs, **changes)


def test_raw_observation_matches_the_feature_matrix(built_policy: Path, problem: dict[str, Any]) -> None:
    policy = AssistPolicy.load(built_policy, allow_unsigned=True)
    raw, _ = policy.predict_features(problem["X"][:20])
    for i in range(20):
        x = policy.features(_obs(problem, i))
        assert not isinstance(x, str)
        np.testing.assert_array_equal(x, problem["X"][i])
        pred = policy.predict(_obs(problem, i))
        assert pred.fallback is None
        assert pred.angular == pytest.approx(float(np.clip(raw[i, 0], -0.5, 0.5)), rel=1e-12)
        assert pred.linear == pytest.approx(float(problem["user_lin"][i]))  # bypass: user_lin
        assert pred.clamped == (abs(raw[i, 0]) > 0.5)


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"gaze": None}, "gaze missing"),
        ({"gaze": Gaze(float("nan"), True, 0.9, T)}, "gaze not valid"),
        ({"gaze": Gaze(0.1, False, 0.9, T)}, "gaze not valid"),
        ({"gaze": Gaze(0.1, True, 0.1, T)}, "gaze confidence"),
        ({"gaze": Gaze(0.1, True, 0.9, T - 400_000_000)}, "gaze stale"),
        ({"scans": [None, None, None]}, "scan 0 missing"),
        ({"scans": [Scan(np.ones(10))] * 3}, "scan 0 has shape"),
        ({"scans": []}, "0 scans given"),
    ],
)
def test_bad_inputs_pass_the_driver_through(
    built_policy: Path, problem: dict[str, Any], change: dict[str, Any], reason: str
) -> None:
    policy = AssistPolicy.load(built_policy, allow_unsigned=True)
    pred = policy.predict(_obs(problem, 0, **change))
    assert pred.fallback is not None and reason in pred.fallback
    assert (pred.linear, pred.angular) == (float(problem["user_lin"][0]), float(problem["user_ang"][0]))


def test_stale_scan_passes_through(built_policy: Path, problem: dict[str, Any]) -> None:
    obs = _obs(problem, 1)
    scans = list(obs.scans)
    scans[2] = Scan(problem["ranges"][2][1], stamp_ns=T - 900_000_000)
    pred = AssistPolicy.load(built_policy, allow_unsigned=True).predict(dataclasses.replace(obs, scans=scans))
    assert pred.fallback == "scan 2 stale"


@pytest.mark.parametrize("user", [None, Command(float("nan"), 0.0), Command(0.3, 0.1, T - 10**9)])
def test_no_usable_driver_command_means_stop(
    built_policy: Path, problem: dict[str, Any], user: Command | None
) -> None:
    pred = AssistPolicy.load(built_policy, allow_unsigned=True).predict(_obs(problem, 0, user=user))
    assert (pred.linear, pred.angular) == (0.0, 0.0)
    assert pred.fallback is not None and "stop" in pred.fallback


@pytest.mark.parametrize("value", [np.nan, 0.0, -1.0])
def test_scan_without_a_valid_beam_falls_back(built_policy: Path, problem: dict[str, Any], value: float) -> None:
    """Issue 18: all-NaN, zero and negative scans used to give the same "clear space" assistance."""
    bad_scans = [Scan(np.full(682, value), stamp_ns=T) for _ in range(3)]
    pred = AssistPolicy.load(built_policy, allow_unsigned=True).predict(_obs(problem, 0, scans=bad_scans))
    assert pred.fallback == "scan 0 has no valid beam"
    assert (pred.linear, pred.angular) == (float(problem["user_lin"][0]), float(problem["user_ang"][0]))


@pytest.mark.parametrize(("change", "reason"), [
    ({"angle_increment": math.nan}, "not a finite number"),
    ({"angle_increment": 0.0}, "angle increment is 0"),
    ({"mount_x": math.inf}, "not a finite number"),
    ({"range_max": 0.0}, "range limits are impossible"),
    ({"n_beams": 0}, "no beam"),
])
def test_impossible_scanner_geometry_falls_back(
    built_policy: Path, problem: dict[str, Any], change: dict[str, Any], reason: str
) -> None:
    """The one scanner rule (ladpipe.runtime.features.geometry_problem): such a scan is missing, as in sync."""
    policy = AssistPolicy.load(built_policy, allow_unsigned=True)
    obs = _obs(problem, 0)
    geometry = dataclasses.replace(policy.scanners[1], **change)
    scans = list(obs.scans)
    scans[1] = dataclasses.replace(scans[1], geometry=geometry)
    pred = policy.predict(dataclasses.replace(obs, scans=scans))
    assert pred.fallback is not None and pred.fallback.startswith("scan 1 unusable: ") and reason in pred.fallback
    assert (pred.linear, pred.angular) == (float(problem["user_lin"][0]), float(problem["user_ang"][0]))


def test_minus_inf_is_the_nearest_range_not_clear_space(built_policy: Path, problem: dict[str, Any]) -> None:
    """REP 117: -Inf is an object too close to measure; +Inf (no return) is clear space."""
    policy = AssistPolicy.load(built_policy, allow_unsigned=True)
    near = [Scan(np.full(682, -np.inf), stamp_ns=T) for _ in range(3)]
    clear = [Scan(np.full(682, np.inf), stamp_ns=T) for _ in range(3)]
    x_near, x_clear = policy.features(_obs(problem, 0, scans=near)), policy.features(_obs(problem, 0, scans=clear))
    assert not isinstance(x_near, str) and not isinstance(x_clear, str)
    assert float(np.max(x_near)) > 0 and float(np.max(x_clear[: policy.spec.beams])) == 0.0
    assert policy.predict(_obs(problem, 0, scans=near)).fallback is None
    assert math.isfinite(policy.predict(_obs(problem, 0, scans=near)).angular)
