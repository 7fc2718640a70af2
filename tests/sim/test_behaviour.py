"""What the simulated people and the chair do: walls hold, the disability shows, shares are realistic."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from ladpipe.sessions import Session
from ladpipe.sim import SessionSpec, SimConfig, load_course, run_session
from ladpipe.sim.gaze import make_failures
from tests.helpers.simlog import read_log, yaw_of

CFG = SimConfig()


@pytest.fixture(scope="module")
def trace_b() -> object:
    spec = SessionSpec(
        id="b",
        course="B",
        duration_s=90.0,
        goals=None,
        help_allowed=True,
        start_ns=CFG.clock.start_ns,
        seed=11,
        index=2,
    )
    return run_session(spec, load_course("B"), CFG)


@pytest.mark.parametrize("session", ["train-A", "test-C-track1-nohelp"])
def test_chair_never_inside_a_wall(sim_dir: Path, sessions: dict[str, Session], session: str) -> None:
    s = sessions[session]
    course = load_course(s.course)
    ch = CFG.chair
    for _, odom in read_log(s.log)["/odom"][::2]:
        p = odom.pose.pose
        assert not course.footprint_collides(
            p.position.x, p.position.y, yaw_of(p.orientation), ch.front, ch.back, ch.half_width
        )


def test_footprint_check_detects_a_wall() -> None:
    course = load_course("A")
    ch = CFG.chair
    assert course.footprint_collides(0.2, 4.0, 0.0, ch.front, ch.back, ch.half_width)
    assert not course.footprint_collides(*course.start, ch.front, ch.back, ch.half_width)


def test_disability_attenuates_right_turns_not_left(trace_b: object) -> None:
    tr = trace_b
    intended, user = tr.intended_ang, tr.user[:, 1]  # type: ignore[attr-defined]
    left, right = intended > 0.4, intended < -0.4
    assert left.sum() > 50 and right.sum() > 50
    gain_left = np.median(user[left] / intended[left])
    gain_right = np.median(user[right] / intended[right])
    assert gain_left > 0.8
    assert gain_right < 0.6 * gain_left


def test_disability_shows_in_the_logged_commands(sim_dir: Path, sessions: dict[str, Session]) -> None:
    cmd = np.array([m.angular.z for _, m in read_log(sessions["train-A"].log)["/user/cmd_vel"]])
    assert np.percentile(cmd, 95) > 1.5 * -np.percentile(cmd, 5), "right turns are weaker than left ones"


def test_help_share_in_range(trace_b: object, sessions: dict[str, Session]) -> None:
    assert 0.10 <= float(trace_b.help.mean()) <= 0.35  # type: ignore[attr-defined]
    for sid in ("train-A", "test-C-track1-help"):
        share = sessions[sid].extra["sim"]["help_share"]
        assert 0.05 <= share <= 0.4, (sid, share)


def test_help_share_matches_the_logged_button(sim_dir: Path, sessions: dict[str, Session]) -> None:
    presses = np.array([m.data for _, m in read_log(sessions["train-A"].log)["/help_button"]])
    assert presses.mean() == pytest.approx(sessions["train-A"].extra["sim"]["help_share"], abs=0.03)


def test_gaze_failures_last_half_a_second_to_three_and_share_about_ten_percent() -> None:
    sched = make_failures(CFG.gaze, 3600.0, np.random.default_rng(0))
    lengths = np.subtract(sched.ends, sched.starts)
    assert lengths.min() >= 0.5 and lengths.max() <= 3.0
    assert 0.07 <= sched.share(3600.0) <= 0.13
    assert 0.3 < np.mean(sched.missing) < 0.7


def test_gaze_failures_in_the_log(trace_b: object) -> None:
    tr = trace_b
    valid = tr.gaze_valid  # type: ignore[attr-defined]
    assert (~valid).any() and np.isnan(tr.gaze_yaw[~valid]).all()  # type: ignore[attr-defined]
    assert (tr.gaze_conf[~valid] == 0).all()  # type: ignore[attr-defined]
    gaps = np.diff(tr.gaze_stamp) / 1e9  # type: ignore[attr-defined]
    assert (gaps > 0.45).any(), "some failures are missing messages"
    lost = (gaps[gaps > 0.1].sum() + (~valid).sum() / CFG.rates.gaze) / tr.truth["duration_s"]  # type: ignore[attr-defined]
    assert lost == pytest.approx(tr.truth["gaze_failure_share"], abs=0.02)  # type: ignore[attr-defined]


def test_help_makes_the_track_faster_or_equal() -> None:
    c = load_course("C")
    cfg = dataclasses.replace(CFG, plan=dataclasses.replace(CFG.plan, track_timeout_s=240.0))
    goals = c.tracks["track1"][:4]
    durations = {}
    for helped in (True, False):
        spec = SessionSpec(
            id="t",
            course="C",
            duration_s=cfg.plan.track_timeout_s,
            goals=goals,
            help_allowed=helped,
            start_ns=cfg.clock.start_ns,
            seed=5,
            index=3,
        )
        tr = run_session(spec, c, cfg)
        assert tr.truth["finished"]
        durations[helped] = tr.truth["duration_s"]
    assert durations[True] <= durations[False] * 1.05
