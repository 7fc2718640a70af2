"""A lab's own recordings end to end by editing only a protocol: a single scanner, a Joy joystick with the help
button, a gaze direction vector, a TwistStamped remote command on its own clock (examples/lab/)."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from tests.helpers.paths import REPO
from tests.helpers.repro import run_ok

LAB = REPO / "examples" / "lab"
PROTOCOL = LAB / "my-lab.yaml"

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The lab's bags and sessions.yaml in ``<work>/raw``; returns ``<work>``."""
    work = tmp_path_factory.mktemp("lab")
    spec = importlib.util.spec_from_file_location("make_recording", LAB / "make_recording.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["make_recording"] = module
    spec.loader.exec_module(module)
    module.make_recordings(work / "raw", minutes=0.75, seed=1)
    return work


@pytest.fixture(scope="module")
def lab(recordings: Path) -> Path:
    work = recordings
    params: dict[str, Any] = yaml.safe_load((REPO / "params.yaml").read_text())
    params["protocol"] = str(PROTOCOL)
    small = {"reducers": ["SubSamp16"], "models": ["Ridge"], "trials": 3, "startup_trials": 2, "bootstrap": 50}
    params["sweep"].update(small, loco=False)
    (work / "params.yaml").write_text(yaml.safe_dump(params))
    run_ok(["ladpipe", "ingest", "raw/sessions.yaml", "--out", "ingested", "--no-progress"], work)
    run_ok(["ladpipe", "sync", "--ingested", "ingested", "--out", "synced", "--protocol", str(PROTOCOL)], work)
    run_ok(["ladpipe", "dataset", "--synced", "synced", "--out", "dataset", "--protocol", str(PROTOCOL)], work)
    run_ok(["ladpipe", "sweep", "--dataset", "dataset", "--out", "sweep", "--params", "params.yaml"], work)
    run_ok(["ladpipe", "train", "--dataset", "dataset", "--out", "policy", "--params", "params.yaml",
            "--sweep-dir", "sweep", "--protocol", str(PROTOCOL)], work)
    return work


def test_the_lab_topics_reach_the_dataset(lab: Path) -> None:
    info = json.loads((lab / "dataset" / "info.json").read_text())
    assert info["protocol"]["name"] == "my-lab"
    assert info["rows_train"] > 100 and info["rows_test"] > 100
    (scanner,) = info["scanners"]  # one scanner, its mount from the bag's /tf_static
    assert scanner["topic"] == "/base_scan" and scanner["mount_x"] == pytest.approx(0.5, abs=1e-6)
    pooled = info["alignment"]["demonstrators"]["OT2"]
    # the simulated expert behind these bags waits 250 ms and her link adds 8 ms
    assert abs(pooled["delay_ms"] - 258.0) <= 10.0
    assert info["floor"]["truth_rmse"] is None  # not the simulator's recording: no truth claimed


def test_the_policy_carries_the_lab_geometry(lab: Path) -> None:
    manifest = json.loads((lab / "policy" / "manifest.json").read_text())
    assert manifest["protocol"]["name"] == "my-lab"
    (scanner,) = manifest["features"]["scanners"]
    assert scanner["topic"] == "/base_scan"


def test_replay_reads_the_lab_bag_through_the_protocol_mapping(lab: Path) -> None:
    out = run_ok(["ladpipe", "replay", "policy", "raw/test-C-track1-help.bag", "--json", "--allow-unsigned"],
                 lab).stdout
    summary = json.loads(out)
    assert summary["ticks"] > 50
    assert summary["assisted"] > 0.5 * summary["ticks"]  # Joy axes and the gaze vector read by the mapping
    assert summary["rmse"]["assist_ang"]["n"] > 0  # the expert's TwistStamped found by its type
    assert summary["mounts"]["/base_scan"]["source"] == "tf"


def test_table2_from_the_lab_trials_without_any_simulator_key(recordings: Path) -> None:
    manifest = (recordings / "raw" / "sessions.yaml").read_text()
    assert "sim" not in manifest
    doc = json.loads(run_ok(["ladpipe", "trials", "raw/sessions.yaml", "--protocol", str(PROTOCOL), "--json"],
                            recordings).stdout)
    trials = {t["session"]: t for t in doc["trials"]}
    assert {t["condition"] for t in trials.values()} == {"nohelp", "human", "policy"}
    for t in trials.values():
        assert t["finished"] and 60.0 < t["completion_s"] < 360.0
        assert t["jerk_topic"] == "/base/cmd_vel" and t["jerk_rms"] > 0
        assert t["clearance_min_m"] > 0 and t["path_m"] > 20.0
        assert t["safety_stops"] is not None and t["collisions"] is not None  # the base's own topics
        assert t["fallbacks"] is None  # no policy on this chair: no fallback topic
    assert trials["test-C-track1-help"]["help_requests"] > 0 == trials["test-C-track1-nohelp"]["help_requests"]
    assert any(t["safety_stops"] for t in trials.values())  # the UInt8 safety state read by the expression
    rows = {(r["track"], r["condition"]): r for r in doc["rows"]}
    assert rows[("track1", "human")]["improvement"] == pytest.approx(
        1 - trials["test-C-track1-help"]["completion_s"] / trials["test-C-track1-nohelp"]["completion_s"]
    )
    low, high = rows[("all", "human")]["improvement_low"], rows[("all", "human")]["improvement_high"]
    assert low <= rows[("all", "human")]["improvement"] <= high
    assert rows[("track1", "policy")]["improvement"] is not None  # the stand-in: the driver alone again


@pytest.mark.parametrize("args", [["--delay-swing", "-1"], ["--delay", "0.1", "--delay-swing", "0.2"],
                                  ["--delay-swing", "nan"]])
def test_the_recording_script_refuses_a_delay_it_cannot_simulate(tmp_path: Path, args: list[str]) -> None:
    """The expert's wandering delay (``--delay``, ``--delay-swing``) is checked before anything is written."""
    proc = subprocess.run([sys.executable, str(LAB / "make_recording.py"), str(tmp_path / "out"), *args],
                          check=False, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("make_recording.py: error: --delay")
    assert not (tmp_path / "out").exists()
