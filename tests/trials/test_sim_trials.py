"""Table II from a small simulated closed loop: the figures come from the logs, the simulator's truth only
cross-checks them, and a manifest without any ``sim:`` key gives the same table and report."""

from __future__ import annotations

import copy
import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest
import yaml

from ladpipe.errors import DataError
from ladpipe.protocol import Marker, Protocol, load_protocol
from ladpipe.report import build_report
from ladpipe.report.inputs import ReportInputs
from ladpipe.sessions import read_sessions
from ladpipe.sim import simulate_experiment
from ladpipe.trials import measure_trial, trials_table

PROTOCOL = load_protocol("generalisation-2019")
RUN = ["test-C-track1-nohelp", "test-C-track1-help", "test-C-track1-policy"]
TICK_S = 1.0 / PROTOCOL.rate_hz


@pytest.fixture(scope="module")
def cautious_policy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An artifact that trusts no gaze estimate, so it falls back to the driver's command on every tick: the
    chair finishes the track (as without help), and every help tick is a recorded fallback."""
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
    meta["sampling"]["gaze"]["min_confidence"] = 2.0
    return export_policy(pipe, tmp_path_factory.mktemp("policy") / "assist-policy", meta=meta, probe=problem["X"][:8])


@pytest.fixture(scope="module")
def loop(cautious_policy: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The whole track 1 of course C once per condition, the policy on the chair in the third."""
    out = tmp_path_factory.mktemp("loop")
    return simulate_experiment(out, seed=3, policy=cautious_policy, repeats=1, sessions=RUN, plots=False)


@pytest.fixture(scope="module")
def stripped(loop: Path) -> Path:
    """The same manifest with every ``sim:`` key removed, as a lab's own trials have none."""
    doc = yaml.safe_load(loop.read_text())
    for entry in doc["sessions"]:
        entry.pop("sim")
        entry["log"] = str(loop.parent / entry["log"])
    dest = loop.parent.parent / f"{loop.parent.name}-stripped.yaml"
    dest.write_text(yaml.safe_dump(doc, sort_keys=False))
    return dest


def test_the_simulator_names_each_trials_condition(loop: Path) -> None:
    assert {s.id: s.condition for s in read_sessions(loop)} == {
        "test-C-track1-nohelp": "nohelp", "test-C-track1-help": "human", "test-C-track1-policy": "policy"
    }


def test_log_derived_figures_match_the_simulators_truth(loop: Path) -> None:
    table = trials_table([loop], PROTOCOL)
    truth = {s.id: s.extra["sim"] for s in read_sessions(loop)}
    assert len(table.trials) == 3
    for t in table.trials:
        sim = truth[t.session]
        assert sim["finished"] and t.finished
        assert abs(t.completion_s - sim["completion_s"]) <= TICK_S, t.session  # type: ignore[operator]
        assert 20.0 < t.path_m < 200.0 and 0.0 < t.clearance_min_m <= t.clearance_mean_m  # type: ignore[operator]
        assert t.jerk_topic == "/cmd_vel" and t.jerk_rms is not None and t.jerk_rms > 0
        assert (t.safety_stops, t.collisions) == (sim["safety_stops"], sim["collisions"])  # /safety_stop, /bumper
    assert any(t.safety_stops for t in table.trials)  # track 1 passes close enough to halt the chair
    by_id = {t.session: t for t in table.trials}
    assert by_id["test-C-track1-nohelp"].help_requests == 0 < by_id["test-C-track1-help"].help_requests  # type: ignore[operator]
    pol, sim = by_id["test-C-track1-policy"], truth["test-C-track1-policy"]
    assert sim["fallbacks"] == sim["policy_help_ticks"] > 0  # the artifact falls back on every tick
    assert pol.fallbacks == pol.help_ticks  # so does the log's count, with help sampled as the log has it
    assert abs(pol.help_ticks - sim["policy_help_ticks"]) <= 0.1 * sim["policy_help_ticks"] + 2  # type: ignore[operator]
    assert by_id["test-C-track1-nohelp"].fallbacks is None  # no policy, no fallback topic
    rows = {r["condition"]: r for r in table.rows}
    assert set(rows) == {"nohelp", "human", "policy"}
    assert rows["human"]["improvement"] == pytest.approx(
        1 - by_id["test-C-track1-help"].completion_s / by_id["test-C-track1-nohelp"].completion_s  # type: ignore[operator]
    )


def _protocol(**trials: Any) -> Protocol:
    return dataclasses.replace(PROTOCOL, trials=dataclasses.replace(PROTOCOL.trials, **trials))


def test_markers_finish_region_topic_and_timeout(loop: Path) -> None:
    nohelp = next(s for s in read_sessions(loop) if s.condition == "nohelp")
    logged = measure_trial(nohelp, PROTOCOL)
    assert logged.completion_s is not None
    goal = (11.0, 11.0)  # goal 7 of course C: track 1's fifth goal and its last; reached within 0.45 m
    reached = measure_trial(nohelp, _protocol(finish=Marker("region", region=(*goal, 0.45))))
    assert reached.finished and reached.completion_s is not None  # the first time the chair is there
    assert 0 < reached.completion_s < 0.8 * logged.completion_s and reached.path_m < 0.8 * logged.path_m
    assert not measure_trial(nohelp, _protocol(finish=Marker("region", region=(-50.0, -50.0, 0.45)))).finished
    stopped = measure_trial(nohelp, _protocol(finish=Marker("topic", topic="/trial/finish"), start=Marker("log_start")))
    assert not stopped.finished and stopped.completion_s is None
    assert stopped.path_m == pytest.approx(logged.path_m, rel=0.01)
    assert stopped.start_ns < logged.start_ns  # the log's start comes before the first motion
    assert not measure_trial(nohelp, _protocol(timeout_s=logged.completion_s)).finished
    with pytest.raises(DataError) as err:  # one line naming the log, not the temporary folder it was read into
        measure_trial(nohelp, _protocol(start=Marker("topic", topic="/go")))
    assert err.value.path == str(nohelp.log) and "no /go message marks the trial's start" in err.value.line()


def _report(tmp: Path, closed_loop: Path) -> dict[str, Any]:
    inputs = ReportInputs(
        sessions=tmp / "absent.yaml", ingested=tmp / "none", synced=tmp / "none", dataset=tmp / "none",
        sweep=tmp / "none", artifact=tmp / "none", closed_loop=closed_loop, params=tmp / "params.yaml",
    )
    (tmp / "params.yaml").write_text("protocol: generalisation-2019\n")
    out = tmp / f"site-{closed_loop.stem}"
    build_report(out, params_path=tmp / "params.yaml", inputs=inputs)
    return dict(json.loads((out / "report.json").read_text()))


def test_table2_is_the_same_without_any_sim_key(loop: Path, stripped: Path, tmp_path: Path) -> None:
    assert "sim" not in stripped.read_text()
    with_truth, without = _report(tmp_path, loop), _report(tmp_path, stripped)
    keys = sorted(k for k in with_truth if k.startswith("completion_improvement_"))
    assert keys == sorted(k for k in without if k.startswith("completion_improvement_"))
    assert "completion_improvement_demonstrator_track1" in keys and "completion_improvement_policy_track1" in keys
    for k in keys:
        assert abs(with_truth[k] - without[k]) <= 0.01, k
    assert with_truth["completion_vs_sim_max_abs_diff_s"] <= TICK_S
    assert "completion_vs_sim_max_abs_diff_s" not in without
    page = (tmp_path / f"site-{stripped.stem}" / "report.md").read_text()
    assert "machine help" in page and "No Table II" not in page
