"""The closed loop: a learned policy drives the test tracks through ladpipe.runtime (issue 8), and Table II."""

from __future__ import annotations

import copy
import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from ladpipe.errors import DataError, UsageError, VerificationError
from ladpipe.sessions import Session, read_sessions, write_sessions
from ladpipe.sim import SessionSpec, load_course, plan_sessions, run_session, simulate_experiment, table2
from tests.helpers.simlog import SHORT, read_log, stamp_ns, times

#: Test tracks capped at 30 s: long enough for several help presses.
CFG = dataclasses.replace(SHORT, plan=dataclasses.replace(SHORT.plan, track_timeout_s=30.0))
RUN = ["test-C-track1-nohelp", "test-C-track1-policy"]


def _export(out: Path, *, always_fallback: bool) -> Path:
    from sklearn.linear_model import Ridge
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import StandardScaler

    from ladpipe.artifacts.example import example_meta, example_problem
    from ladpipe.artifacts.export import export_policy
    from ladpipe.learn.reducers import SubSample

    problem = example_problem(200, seed=3)
    pipe = Pipeline(
        [("reduce", SubSample(n_bins=16, n_scan=360)), ("scale", StandardScaler()), ("model", Ridge(alpha=1.0))]
    ).fit(problem["X"], problem["y"][:, 0])
    meta = copy.deepcopy(example_meta("SubSamp16", "Ridge", 200, limits=(-0.5, 0.5)))
    if always_fallback:  # no gaze estimate is ever trusted: the runtime passes the driver's command through
        meta["sampling"]["gaze"]["min_confidence"] = 2.0
    return export_policy(pipe, out, meta=meta, probe=problem["X"][:8])


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("artifacts")
    return {
        "ridge": _export(root / "ridge", always_fallback=False),
        "fallback": _export(root / "fallback", always_fallback=True),
    }


@pytest.fixture(scope="module")
def loop(artifacts: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Session]:
    out = tmp_path_factory.mktemp("loop")
    simulate_experiment(out, seed=7, config=CFG, policy=artifacts["ridge"], repeats=1, sessions=RUN, plots=False)
    return {s.id: s for s in read_sessions(out / "sessions.yaml")}


def test_never_helping_policy_reproduces_the_no_help_run(artifacts: dict[str, Path], tmp_path: Path) -> None:
    simulate_experiment(
        tmp_path, seed=7, config=CFG, policy=artifacts["fallback"], repeats=1, sessions=RUN, plots=False
    )
    runs = {s.id: s for s in read_sessions(tmp_path / "sessions.yaml")}
    nohelp, pol = runs["test-C-track1-nohelp"].extra["sim"], runs["test-C-track1-policy"].extra["sim"]
    assert pol["help_share"] > 0.05, "the driver asked for help"
    assert pol["fallbacks"] == pol["policy_help_ticks"] > 0, "and every help tick fell back"
    assert set(pol["fallback_reasons"]) == {"gaze confidence # below #"}
    assert (pol["duration_s"], pol["goals_reached"]) == (nohelp["duration_s"], nohelp["goals_reached"])
    a = read_log(tmp_path / "test-C-track1-nohelp.mcap")
    b = read_log(tmp_path / "test-C-track1-policy.mcap")
    assert [m.pose.pose.position.x for _, m in a["/odom"]] == [m.pose.pose.position.x for _, m in b["/odom"]]
    assert [m.angular.z for _, m in a["/cmd_vel"]] == [m.angular.z for _, m in b["/cmd_vel"]]


def test_policy_session_is_a_normal_log_with_its_own_topic(
    loop: dict[str, Session], artifacts: dict[str, Path]
) -> None:
    s = loop["test-C-track1-policy"]
    assert (s.role, s.demonstrator, s.track, s.course) == ("test", "policy", "track1", "C")
    truth = s.extra["sim"]
    log = read_log(s.log)
    assert "/assist/cmd_vel" not in log, "no demonstrator in a policy session"
    pol = log["/policy/cmd_vel"]
    stamps = np.array([stamp_ns(m.header) for _, m in pol])
    assert np.all(stamps % 250_000_000 == 0), "ticks on the 4 Hz grid of the chair clock"
    assert np.array_equal(times(pol) - stamps, np.full(len(pol), round(truth["policy_latency_s"] * 1e9)))
    assert len(pol) == truth["policy_ticks"] == pytest.approx(truth["duration_s"] * 4, abs=1)
    with s.log.open("rb") as fh:
        meta = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}["ladpipe.sim"]
    manifest = json.loads((artifacts["ridge"] / "manifest.json").read_text())
    assert meta["policy_name"] == manifest["name"] and meta["policy_version"] == manifest["version"]
    assert meta["policy_content_hash"] == manifest["content_hash"] == truth["policy"]["content_hash"]


def test_policy_command_drives_the_chair_while_help_is_pressed(loop: dict[str, Session]) -> None:
    log = read_log(loop["test-C-track1-policy"].log)
    pol_t = times(log["/policy/cmd_vel"])
    pol_ang = np.array([m.twist.angular.z for _, m in log["/policy/cmd_vel"]])
    fell_back = np.array([m.data != "" for _, m in log["/policy/fallback"]])
    assert np.array_equal(times(log["/policy/fallback"]), pol_t)
    help_t = times(log["/help_button"])
    pressed = np.array([m.data for _, m in log["/help_button"]])
    cmd_t = times(log["/cmd_vel"])
    sampled = np.isin(cmd_t, help_t)  # steps where the button's state is logged
    cmd_t = cmd_t[sampled]
    joint = np.array([m.angular.z for _, m in log["/cmd_vel"]])[sampled]
    user = np.array([m.angular.z for _, m in log["/user/cmd_vel"]])[sampled]
    held = np.searchsorted(pol_t, cmd_t, side="right") - 1
    helped = pressed[np.searchsorted(help_t, cmd_t, side="right") - 1] & (held >= 0)
    on = helped & ~fell_back[held]
    assert on.sum() > 10 and (helped & fell_back[held]).any()
    # Safety halves rotation near obstacles; elsewhere the chair turns exactly as the policy says ...
    ratio = joint[on] / pol_ang[held[on]]
    assert np.all(np.isclose(ratio, 1.0) | np.isclose(ratio, 0.5))
    assert np.mean(np.isclose(ratio, 1.0)) > 0.5
    # ... and as the driver does without help or when the runtime fell back.
    ratio = joint[~on] / np.where(user[~on] == 0, 1.0, user[~on])
    assert np.all(np.isclose(ratio, 1.0) | np.isclose(ratio, 0.5) | (user[~on] == 0))


def test_truth_counts_safety_and_table2_reads_them(loop: dict[str, Session], tmp_path: Path) -> None:
    truth = loop["test-C-track1-policy"].extra["sim"]
    for key in ("safety_stops", "collisions", "fallbacks", "completion_s", "condition"):
        assert key in truth
    rows = table2(loop["test-C-track1-policy"].log.parent / "sessions.yaml")
    assert [r["track"] for r in rows] == ["track1"]
    assert rows[0]["policy_n"] == rows[0]["nohelp_n"] == 1 and rows[0]["demonstrator_n"] == 0
    assert rows[0]["policy_collisions"] == truth["collisions"]
    assert rows[0]["policy"] == "assist-policy@0.1.0"


def _session(sid: str, track: str, cond: str, completion: float | None, **truth: Any) -> Session:
    demo = {"nohelp": "none", "policy": "policy"}.get(cond, "D1")
    sim = {"condition": cond, "completion_s": completion, "safety_stops": 1, "collisions": 0, **truth}
    return Session(sid, Path(f"{sid}.mcap"), "C", 1, "P1", demo, "test", track, 1, {"sim": sim})


def test_table2_means_spread_and_improvements(tmp_path: Path) -> None:
    pol = {"fallbacks": 2, "policy_help_ticks": 10, "policy": {"name": "p", "version": "1.0.0"}}
    sessions = [
        _session("a1", "track1", "nohelp", 100.0),
        _session("a2", "track1", "nohelp", 110.0),
        _session("a3", "track1", "nohelp", None),  # unfinished: counted, not averaged
        _session("b1", "track1", "demonstrator", 90.0),
        _session("c1", "track1", "policy", 80.0, **pol),
        _session("c2", "track1", "policy", 90.0, **pol),
        _session("d1", "track2", "nohelp", 200.0),
    ]
    write_sessions(tmp_path / "sessions.yaml", sessions)
    rows = {r["track"]: r for r in table2(tmp_path / "sessions.yaml")}
    t1 = rows["track1"]
    assert (t1["nohelp_n"], t1["nohelp_finished"], t1["nohelp_mean_s"]) == (3, 2, 105.0)
    assert t1["nohelp_std_s"] == pytest.approx(np.std([100.0, 110.0], ddof=1))
    assert t1["improvement_demonstrator"] == pytest.approx(1 - 90 / 105)
    assert t1["improvement_policy"] == pytest.approx(1 - 85 / 105)
    assert (t1["policy_fallbacks"], t1["policy_help_ticks"], t1["policy"]) == (4, 20, "p@1.0.0")
    assert t1["nohelp_safety_stops"] == 3 and t1["demonstrator_std_s"] == 0.0
    assert rows["track2"]["policy_n"] == 0 and rows["track2"]["improvement_policy"] is None
    assert rows["all"]["nohelp_n"] == 4 and rows["all"]["nohelp_mean_s"] == pytest.approx(410 / 3)


def test_table2_without_test_sessions_is_one_clear_error(tmp_path: Path) -> None:
    s = Session("x", Path("x.mcap"), "A", 1, "P1", "D1", "train")
    write_sessions(tmp_path / "sessions.yaml", [s])
    with pytest.raises(DataError, match="no test sessions"):
        table2(tmp_path / "sessions.yaml")


def test_repeats_add_fresh_runs_and_keep_the_originals() -> None:
    one = plan_sessions(1.0, 7, CFG)
    three = plan_sessions(1.0, 7, CFG, repeats=3, policy=True)
    assert three[: len(one)] == one, "the default sessions are unchanged"
    ids = [p.spec.id for p in three]
    for track in ("track1", "track2"):
        for cond in ("help", "nohelp", "policy"):
            assert {f"test-C-{track}-{cond}", f"test-C-{track}-{cond}-r2", f"test-C-{track}-{cond}-r3"} <= set(ids)
    by_id = {p.spec.id: p for p in three}
    pol, nohelp = by_id["test-C-track2-policy-r2"], by_id["test-C-track2-nohelp-r2"]
    assert (pol.spec.index, pol.spec.repeat, pol.condition) == (nohelp.spec.index, 1, "policy")
    starts = [p.spec.start_ns for p in three]
    assert starts == sorted(starts) and len(set(starts)) == len(starts)


def test_a_repeat_draws_fresh_noise() -> None:
    c = load_course("C")
    spec = SessionSpec("t", "C", 4.0, c.tracks["track1"], False, CFG.clock.start_ns, 7, 4)
    a = run_session(spec, c, CFG)
    b = run_session(dataclasses.replace(spec, repeat=1), c, CFG)
    again = run_session(spec, c, CFG)
    assert np.array_equal(a.user, again.user) and not np.array_equal(a.user, b.user)


def test_bad_policy_arguments(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="no policy artifact"):
        simulate_experiment(tmp_path / "o", policy=tmp_path / "missing", sessions=RUN)
    with pytest.raises(UsageError, match="--repeats"):
        simulate_experiment(tmp_path / "o", repeats=0)
    (tmp_path / "junk").mkdir()
    with pytest.raises(VerificationError):
        simulate_experiment(tmp_path / "o", policy=tmp_path / "junk", sessions=RUN, config=CFG)


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_two_worker_processes_write_the_same_bytes_as_one(artifacts: dict[str, Path], tmp_path: Path) -> None:
    """Training (random goals, the demonstrator), help and no-help tracks, a repeat and the policy's sessions:
    logs, PNGs and sessions.yaml are byte for byte those of the one-process loop."""
    run = ["train-A", "test-C-track1-help", "test-C-track1-nohelp", "test-C-track2-policy", "test-C-track1-policy-r2"]
    one, two = (
        simulate_experiment(
            tmp_path / name, minutes=0.2, seed=7, config=CFG, policy=artifacts["ridge"], repeats=2, sessions=run,
            jobs=jobs,
        ).parent
        for name, jobs in (("one", 1), ("two", 2))
    )
    a, b = _files(one), _files(two)
    assert len(a) == 2 * len(run) + 1 and sorted(a) == sorted(b)
    assert [name for name in a if a[name] != b[name]] == []
    assert [s.id for s in read_sessions(two / "sessions.yaml")] == run, "plan order, whichever finished first"


def test_an_error_in_a_worker_is_its_one_line_and_leaves_no_partial_file(tmp_path: Path) -> None:
    (tmp_path / "test-C-track2-nohelp.mcap").mkdir()  # the worker's log write fails on it
    with pytest.raises(UsageError, match="is a folder, not a file") as exc:
        simulate_experiment(tmp_path, seed=7, config=CFG, sessions=[RUN[0], "test-C-track2-nohelp"], jobs=2)
    assert exc.value.path == str(tmp_path / "test-C-track2-nohelp.mcap") and "\n" not in exc.value.line()
    left = sorted(p.name for p in tmp_path.iterdir())
    assert "sessions.yaml" not in left and not [n for n in left if n.endswith(".tmp")], left
