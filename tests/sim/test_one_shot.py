"""The 2016 one-shot experiment: haptic negotiation, 12 laps at 20 Hz, no help button (issue 9)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from ladpipe.protocol import load_protocol
from ladpipe.sessions import Session, read_sessions
from ladpipe.sim import SimConfig, simulate_experiment
from ladpipe.sim.config import SharedControlConfig
from ladpipe.sim.one_shot import one_shot_config, plan_laps
from ladpipe.sim.shared import HapticNegotiation
from tests.helpers.simlog import read_log, times

CFG = SimConfig()
LAPS = ["lap-01", "lap-02", "lap-03"]


def _settle(
    user: tuple[float, float], assist: tuple[float, float] | None, dt: float = 0.05, secs: float = 4.0
) -> tuple[tuple[float, float], ...]:
    hn = HapticNegotiation(SharedControlConfig(), dt)
    out = hn.step(user, assist)
    for _ in range(round(secs / dt) - 1):
        out = hn.step(user, assist)
    return out


def test_paper_gains() -> None:
    c = SharedControlConfig()
    assert (c.kp, c.kd_hn, c.kd_no) == (15.0, 0.25, 0.2)


def test_user_alone_gets_her_command_and_the_released_device_follows() -> None:
    hip_u, hip_a, joint = _settle((0.5, -0.3), None)
    np.testing.assert_allclose(joint, (0.5, -0.3), rtol=1e-3)
    np.testing.assert_allclose(hip_u, (0.5, -0.3), rtol=1e-3)
    np.testing.assert_allclose(hip_a, (0.25, -0.15), rtol=1e-3)  # the NIP: half way to the user


def test_negotiation_agreeing_adds_opposing_cancels() -> None:
    _, _, agree = _settle((0.4, 0.2), (0.4, 0.2))
    _, _, oppose = _settle((0.4, 0.2), (-0.4, -0.2))
    _, _, alone = _settle((0.4, 0.2), None)
    assert agree[0] > alone[0] > 0.0 and agree[1] > alone[1] > 0.0
    np.testing.assert_allclose(oppose, (0.0, 0.0), atol=1e-9)
    _, _, pulled = _settle((0.4, 0.0), (0.8, 0.5))
    assert pulled[0] > alone[0] and pulled[1] > 0.1, "the assistant pulls the joint command her way"


def test_exact_integration_does_not_depend_on_the_step() -> None:
    a = _settle((0.4, 0.2), (0.1, -0.3), dt=0.05, secs=1.0)
    b = _settle((0.4, 0.2), (0.1, -0.3), dt=0.01, secs=1.0)
    np.testing.assert_allclose(a, b, atol=1e-9)


def test_plan_has_twelve_laps_one_practice_one_demonstration() -> None:
    specs = plan_laps(0, one_shot_config(CFG))
    assert [s.id for s in specs] == [f"lap-{i:02d}" for i in range(1, 13)]
    assert all(s.goals == (2, 3, 1) and not s.help_allowed and s.course == "lab" for s in specs)
    assert len({s.start_ns for s in specs}) == 12


@pytest.fixture(scope="module")
def laps(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Session]:
    out = tmp_path_factory.mktemp("one-shot")
    simulate_experiment(out, seed=3, protocol="one-shot-2016", sessions=LAPS, plots=False)
    return {s.id: s for s in read_sessions(out / "sessions.yaml")}


def test_sessions_are_keyed_by_lap(laps: dict[str, Session]) -> None:
    assert [(s.lap, s.role, s.track, s.course) for s in laps.values()] == [
        (1, "practice", "loop", "lab"),
        (2, "train", "loop", "lab"),
        (3, "test", "loop", "lab"),
    ]
    for s in laps.values():
        t = s.extra["sim"]
        assert t["finished"] and 20.0 < t["duration_s"] < 90.0, (s.id, t["duration_s"])
        assert t["collisions"] == 0
        assert 0.1 < t["assist_engaged_share"] < 0.9, "she intervenes when she sees fit, not always"


def test_topics_rates_and_the_protocol(laps: dict[str, Session]) -> None:
    log = read_log(laps["lap-02"].log)
    assert "/gaze" not in log and "/help_button" not in log
    protocol = load_protocol("one-shot-2016")
    named = {*protocol.scan_topics, *(v for k, v in protocol.topics.items() if k != "scans")}
    assert named <= set(log), "every topic the protocol names is in the log"
    duration = laps["lap-02"].extra["sim"]["duration_s"]
    for topic in ("/user/cmd_vel", "/assist/cmd_vel", "/cmd_vel", "/odom", "/scan_front_left", "/scan_back"):
        rate = (len(log[topic]) - 1) / ((times(log[topic])[-1] - times(log[topic])[0]) / 1e9)
        assert rate == pytest.approx(protocol.rate_hz, rel=0.01), topic
        assert len(log[topic]) == pytest.approx(duration * 20, abs=1)


def test_logged_commands_are_the_negotiation(laps: dict[str, Session]) -> None:
    log = read_log(laps["lap-03"].log)
    user = np.array([[m.linear.x, m.angular.z] for _, m in log["/user/cmd_vel"]])
    assist = np.array([[m.twist.linear.x, m.twist.angular.z] for _, m in log["/assist/cmd_vel"]])
    joint = np.array([[m.linear.x, m.angular.z] for _, m in log["/cmd_vel"]])
    # Released, her device rests at the NIP, half the (pre-safety) joint command; engaged it departs from it.
    gap = np.abs(assist[:, 0] - joint[:, 0] / 2)
    assert np.mean(gap < 0.02) > 0.1 and np.mean(gap > 0.1) > 0.1
    assert np.corrcoef(user[:, 1], joint[:, 1])[0, 1] > 0.5
    assert not np.allclose(assist, user)


def test_same_seed_same_bytes(tmp_path: Path) -> None:
    short = dataclasses.replace(CFG, one_shot=dataclasses.replace(CFG.one_shot, lap_timeout_s=8.0))
    for name in ("a", "b"):
        simulate_experiment(
            tmp_path / name, seed=1, protocol="one-shot-2016", sessions=["lap-04"], config=short, plots=False
        )
    assert (tmp_path / "a" / "lap-04.mcap").read_bytes() == (tmp_path / "b" / "lap-04.mcap").read_bytes()
