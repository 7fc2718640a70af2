"""Shared simulator outputs: one short experiment written once per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

from ladpipe.sessions import Session, read_sessions
from ladpipe.sim import simulate_experiment
from tests.helpers.simlog import SHORT

SESSIONS = ["train-A", "test-C-track1-help", "test-C-track1-nohelp"]


@pytest.fixture(scope="session")
def sim_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim")
    simulate_experiment(out, minutes=1.0, seed=7, config=SHORT, sessions=SESSIONS)
    return out


@pytest.fixture(scope="session")
def sessions(sim_dir: Path) -> dict[str, Session]:
    return {s.id: s for s in read_sessions(sim_dir / "sessions.yaml")}
