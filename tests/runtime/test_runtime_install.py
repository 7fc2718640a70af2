"""The wheelchair's install: `pip install ladpipe` (the runtime layer and the log readers) in a fresh virtual
environment, with no pipeline libraries, verifies a policy and replays simulated sessions in each log format (the
readers ingest uses); the lab's commands say what is missing."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers.paths import REPO

HEAVY = ("torch", "sklearn", "polars", "scipy", "optuna", "matplotlib", "dvc", "mcap")

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def chair(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh venv with only `pip install <repo>` (the base install) in it."""
    venv = tmp_path_factory.mktemp("chair") / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    proc = subprocess.run([str(venv / "bin" / "pip"), "install", "-q", str(REPO)], capture_output=True, text=True,
                          timeout=900, check=False)
    if proc.returncode != 0 and "Could not find a version" in proc.stderr + proc.stdout:
        pytest.skip(f"the package registry is unreachable: {proc.stderr.strip().splitlines()[-1]}")
    assert proc.returncode == 0, proc.stderr[-2000:]
    return venv


def test_base_install_has_no_pipeline_libraries(chair: Path) -> None:
    code = f"import importlib.util as u; print([m for m in {HEAVY!r} if u.find_spec(m)])"
    out = subprocess.run([str(chair / "bin" / "python"), "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_chair_verifies_and_replays(chair: Path, built_policy: Path, sim_log: Path) -> None:
    ladpipe = str(chair / "bin" / "ladpipe")
    verify = subprocess.run([ladpipe, "verify", str(built_policy), "--allow-unsigned"], capture_output=True, text=True,
                            check=False)
    assert verify.returncode == 0, verify.stderr
    replay = subprocess.run([ladpipe, "replay", str(built_policy), str(sim_log), "--json", "--allow-unsigned"],
                            capture_output=True,
                            text=True, check=False, timeout=300)
    assert replay.returncode == 0, replay.stderr
    result = json.loads(replay.stdout)
    assert result["ticks"] > 20 and "p99" in result["latency_ms"]


def test_lab_commands_name_the_missing_install(chair: Path, tmp_path: Path) -> None:
    proc = subprocess.run([str(chair / "bin" / "ladpipe"), "sync", "--ingested", str(tmp_path)],
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 1
    assert "ladpipe[pipeline]" in proc.stderr and "Traceback" not in proc.stderr
