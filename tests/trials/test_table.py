"""Table II's rows from trials' figures, the bootstrap interval, and the trial manifest and protocol checks."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ladpipe.errors import DataError, ProtocolError
from ladpipe.protocol import Marker, load_protocol
from ladpipe.sessions import Session, read_sessions, write_sessions
from ladpipe.trials import TrialFigures, improvement, read_trials
from ladpipe.trials.table import _rows

PROTOCOL = load_protocol("generalisation-2019")


BASE = TrialFigures(
    session="", track="track1", condition="nohelp", day=1, start_ns=0, finish_ns=0, finished=True,
    completion_s=None, path_m=10.0, clearance_min_m=0.5, clearance_mean_m=1.0, safety_stops=None,
    collisions=None, help_requests=0, fallbacks=None, help_ticks=None, jerk_rms=1.0, jerk_topic="/cmd_vel",
)


def _trial(session: str, track: str, condition: str, completion: float | None, **figures: Any) -> TrialFigures:
    return dataclasses.replace(
        BASE, session=session, track=track, condition=condition, completion_s=completion,
        finished=completion is not None, **figures,
    )


def test_improvement_is_one_minus_the_ratio_of_means_with_a_seeded_interval() -> None:
    helped, alone = [80.0, 90.0, 85.0], [100.0, 110.0, 105.0]
    point, low, high = improvement(helped, alone, resamples=500, seed=0)
    assert point == pytest.approx(1 - 85.0 / 105.0)
    assert low < point < high
    assert (point, low, high) == improvement(helped, alone, resamples=500, seed=0)
    assert improvement(helped, alone, resamples=500, seed=1)[1:] != (low, high)
    # by hand: the same generator, the same resamples
    rng = np.random.default_rng(0)
    h = rng.choice(np.array(helped), size=(500, 3)).mean(axis=1)
    a = rng.choice(np.array(alone), size=(500, 3)).mean(axis=1)
    assert (low, high) == tuple(np.percentile(1 - h / a, [2.5, 97.5]))
    assert improvement([80.0], [100.0], resamples=100, seed=0) == pytest.approx((0.2, 0.2, 0.2))


def test_rows_per_track_and_condition_then_all() -> None:
    trials = [
        _trial("a", "track1", "nohelp", 100.0, help_requests=0),
        _trial("b", "track1", "human", 80.0, help_requests=4),
        _trial("c", "track1", "policy", 90.0, fallbacks=2, help_ticks=40),
        _trial("d", "track1", "policy", 92.0, fallbacks=4, help_ticks=60),
        _trial("e", "track1", "policy", None, fallbacks=0, help_ticks=10),
        _trial("f", "track2", "nohelp", 200.0),
    ]
    rows = _rows(trials, PROTOCOL)
    assert [(r["track"], r["condition"]) for r in rows] == [
        ("track1", "nohelp"), ("track1", "human"), ("track1", "policy"), ("track2", "nohelp"),
        ("all", "nohelp"), ("all", "human"), ("all", "policy"),
    ]
    pol = rows[2]
    assert (pol["n"], pol["finished"], pol["completion_times_s"]) == (3, 2, [90.0, 92.0])
    assert pol["completion_s_mean"] == 91.0 and pol["completion_s_std"] == pytest.approx(np.sqrt(2.0))
    assert pol["improvement"] == pytest.approx(0.09) and pol["improvement_low"] <= 0.09 <= pol["improvement_high"]
    assert pol["fallbacks_mean"] == 2.0 and pol["help_ticks"] == 110
    assert rows[1]["improvement"] == pytest.approx(0.2) and rows[1]["help_requests_mean"] == 4.0
    assert rows[0]["improvement"] is None and rows[0]["safety_stops_mean"] is None
    assert rows[3]["completion_s_std"] == 0.0
    assert rows[6]["improvement"] == pytest.approx(1 - 91.0 / 150.0)


def test_each_days_help_is_compared_with_that_days_driving_alone() -> None:
    trials = [
        _trial("a1", "track1", "nohelp", 100.0, day=1),
        _trial("h1", "track1", "human", 90.0, day=1),
        _trial("a2", "track1", "nohelp", 200.0, day=2),
        _trial("p2", "track1", "policy", 150.0, day=2),
    ]
    rows = {(r["day"], r["condition"]): r for r in _rows(trials, PROTOCOL)}
    assert set(rows) == {(1, "nohelp"), (1, "human"), (2, "nohelp"), (2, "policy")}
    assert rows[(1, "human")]["improvement"] == pytest.approx(0.1)
    assert rows[(2, "policy")]["improvement"] == pytest.approx(0.25)


def _session(sid: str, **extra: object) -> Session:
    return Session(sid, Path(f"{sid}.mcap"), "C", 1, "P1", "none", "test", track="track1", extra=dict(extra))


def test_trials_are_the_sessions_naming_a_condition(tmp_path: Path) -> None:
    write_sessions(tmp_path / "a.yaml", [_session("x", condition="nohelp"), _session("y")])
    assert [s.id for s in read_trials([tmp_path / "a.yaml"])] == ["x"]
    write_sessions(tmp_path / "b.yaml", [_session("x", condition="human")])
    with pytest.raises(DataError, match="also in"):
        read_trials([tmp_path / "a.yaml", tmp_path / "b.yaml"])
    write_sessions(tmp_path / "c.yaml", [_session("y")])
    with pytest.raises(DataError, match="no session names a condition"):
        read_trials([tmp_path / "c.yaml"])
    write_sessions(tmp_path / "d.yaml", [_session("z", condition="demonstrator")])
    with pytest.raises(DataError, match="condition 'demonstrator' not in"):
        read_sessions(tmp_path / "d.yaml")


def test_the_protocol_trials_section_is_validated_once(tmp_path: Path) -> None:
    assert PROTOCOL.trials.start == Marker("first_motion") and PROTOCOL.trials.finish == Marker("log_end")
    assert PROTOCOL.trials.fallback == "/policy/fallback" and PROTOCOL.trials.timeout_s == 360.0
    text = (Path(PROTOCOL.source).read_text() + "\n").replace("trials:\n", "trials:\n  unknown: 1\n")
    text = text.replace("start: first_motion", "start: {topic: /go}")
    text = text.replace("finish: log_end", "finish: {region: {x: 1.0, y: 2.0, radius: -1}}")
    text = text.replace("bootstrap: 2000", "bootstrap: 0\n  safety_stop: {topic: /stop, value: 'data >'}")
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    with pytest.raises(ProtocolError) as err:
        load_protocol(bad)
    for part in ("unknown 'trials' keys ['unknown']", "'trials.finish' must be one of", "'trials.bootstrap'",
                 "'trials.safety_stop.value'"):
        assert part in str(err.value)
    good = tmp_path / "good.yaml"
    good.write_text(text.replace("  unknown: 1\n", "").replace("radius: -1", "radius: 0.5")
                    .replace("bootstrap: 0", "bootstrap: 10").replace("'data >'", "'data > 0'"))
    trials = load_protocol(good).trials
    assert trials.start == Marker("topic", topic="/go")
    assert trials.finish == Marker("region", region=(1.0, 2.0, 0.5))
    assert trials.safety_stop is not None and trials.safety_stop.value == "data > 0"
