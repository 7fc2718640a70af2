"""The demonstrator's logged command is f(logged inputs) up to its documented noise and delay."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ladpipe.runtime.features import ScannerGeometry, invert, merge_scans
from ladpipe.sessions import Session
from ladpipe.sim import SimConfig, demonstrator_function
from tests.helpers.simlog import read_log, times, yaw_of

CFG = SimConfig().demonstrator
SCANS = ("/scan_front_left", "/scan_front_right", "/scan_back")


def _inputs(
    log: dict[str, list[tuple[int, object]]], truth: dict[str, float], lag_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The demonstrator's inputs as logged ``lag_s`` before each of her commands (after the first second):
    inverted merged scans, fresh gaze yaw (NaN without), the driver's angular command; and her command."""
    mounts = {tf.child_frame_id: tf.transform for tf in log["/tf_static"][0][1].transforms}  # type: ignore[attr-defined]
    geoms, scan_t, scan_r = [], [], []
    for topic in SCANS:
        first = log[topic][0][1]
        tf = mounts[first.header.frame_id]  # type: ignore[attr-defined]
        geoms.append(
            ScannerGeometry(
                first.angle_min,
                first.angle_increment,
                len(first.ranges),
                first.range_min,  # type: ignore[attr-defined]
                first.range_max,
                tf.translation.x,
                tf.translation.y,
                yaw_of(tf.rotation),
            )
        )  # type: ignore[attr-defined]
        scan_t.append(times(log[topic]))
        scan_r.append(np.stack([np.asarray(m.ranges) for _, m in log[topic]]))  # type: ignore[attr-defined]
    g_t = times(log["/gaze"])
    g_ok = np.array([m.valid for _, m in log["/gaze"]])  # type: ignore[attr-defined]
    g_yaw = np.array([m.yaw for _, m in log["/gaze"]])  # type: ignore[attr-defined]
    u_t = times(log["/user/cmd_vel"])
    u_ang = np.array([m.angular.z for _, m in log["/user/cmd_vel"]])  # type: ignore[attr-defined]
    a_t = times(log["/assist/cmd_vel"])
    a_ang = np.array([m.twist.angular.z for _, m in log["/assist/cmd_vel"]])  # type: ignore[attr-defined]
    cutoff = a_t - round((truth["assist_latency_s"] + lag_s) * 1e9)
    keep = cutoff > a_t[0] + 10**9
    cutoff, a_ang = cutoff[keep], a_ang[keep]
    idx = [np.searchsorted(t, cutoff, side="right") - 1 for t in scan_t]
    merged = invert(merge_scans([r[i] for r, i in zip(scan_r, idx, strict=True)], geoms))
    gi = np.searchsorted(g_t, cutoff, side="right") - 1
    fresh = g_ok[gi] & (cutoff - g_t[gi] <= round(CFG.gaze_max_age * 1e9))
    gaze = np.where(fresh, g_yaw[gi], math.nan)
    ui = np.searchsorted(u_t, cutoff, side="right") - 1
    return merged, gaze, u_ang[ui], a_ang


def _residuals(log: dict[str, list[tuple[int, object]]], truth: dict[str, float], lag_s: float) -> np.ndarray:
    merged, gaze, user_ang, assist_ang = _inputs(log, truth, lag_s)
    return np.asarray(assist_ang - demonstrator_function(merged, gaze, user_ang, CFG))


@pytest.fixture(scope="module")
def train_log(sessions: dict[str, Session]) -> tuple[dict[str, list[tuple[int, object]]], dict[str, float]]:
    s = sessions["train-A"]
    return read_log(s.log), s.extra["sim"]


def test_assist_is_f_of_logged_inputs_up_to_noise(train_log: tuple[dict, dict]) -> None:  # type: ignore[type-arg]
    log, truth = train_log
    res = _residuals(log, truth, truth["demonstrator_delay_s"])
    assert abs(res.mean()) < 0.2 * truth["noise_std"]
    assert res.std() == pytest.approx(truth["noise_std"], rel=0.15)


def test_wrong_delay_does_not_reproduce(train_log: tuple[dict, dict]) -> None:  # type: ignore[type-arg]
    log, truth = train_log
    assert _residuals(log, truth, 0.0).std() > 1.5 * truth["noise_std"]


def test_f_beats_a_trivial_baseline(train_log: tuple[dict, dict]) -> None:  # type: ignore[type-arg]
    log, truth = train_log
    a = np.array([m.twist.angular.z for _, m in log["/assist/cmd_vel"]])  # type: ignore[attr-defined]
    assert a.std() > 4 * truth["noise_std"], "the signal is well above the noise floor"


def test_f_turns_away_from_obstacles_and_undoes_the_disability() -> None:
    free = np.zeros(360)
    left = free.copy()
    left[200:240] = 1 / 0.6  # obstacle ahead-left
    assert demonstrator_function(left, math.nan, 0.0)[0] < 0 < demonstrator_function(left[::-1], math.nan, 0.0)[0]
    right_turn = demonstrator_function(free, math.nan, -0.1)[0]
    left_turn = demonstrator_function(free, math.nan, 0.1)[0]
    assert -right_turn > 2 * left_turn > 0
    assert demonstrator_function(free, 0.5, 0.0)[0] > 0.3


def test_the_scan_shapes_the_help_near_obstacles(sessions: dict[str, Session]) -> None:
    """Dropping the scan term from f must change it well beyond the noise, where obstacles are near.

    On this 45-s run of test track 1 (seeds 7-9) dropping the scan changes f by RMSE 3.9-4.2x the noise std
    (0.65-0.70x with the earlier gain k_avoid = 0.9), 5-7x within 0.8 m of an obstacle and 0.1x in the open.
    """
    s = sessions["test-C-track1-help"]
    truth = s.extra["sim"]
    merged, gaze, user_ang, _ = _inputs(read_log(s.log), truth, truth["demonstrator_delay_s"])
    drop = demonstrator_function(merged, gaze, user_ang, CFG) - demonstrator_function(
        np.zeros_like(merged), gaze, user_ang, CFG
    )
    nearest = merged.max(axis=1)  # inverted: the nearest return's 1/r
    close, open_ = nearest > 1 / 0.8, nearest < 1 / 1.25
    assert close.sum() > 100 and open_.sum() > 100, "the track passes both obstacles and open floor"

    def rmse(d: np.ndarray) -> float:
        return float(np.sqrt(np.mean(d * d)))

    noise = truth["noise_std"]
    assert rmse(drop) > 2.0 * noise
    assert rmse(drop[close]) > 4.0 * noise
    assert rmse(drop[open_]) < 0.5 * noise
