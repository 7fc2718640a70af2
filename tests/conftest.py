"""Fixtures every test folder shares: its own chair state, the third-party recordings, a small exported policy
and one short simulated log. Helpers (functions, constants) live in ``tests.helpers``."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import pytest

from tests.helpers.paths import REALDATA


@pytest.fixture(autouse=True)
def _chair_state(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Every test its own accepted-versions state (``$LADPIPE_STATE_DIR``, inherited by subprocesses) and no
    trust store from the caller's shell: what one test accepts never makes another refuse a rollback."""
    from ladpipe.runtime.accepted import STATE_ENV
    from ladpipe.runtime.signature import TRUST_ENV

    state = tmp_path_factory.mktemp("chair-state")
    monkeypatch.setenv(STATE_ENV, str(state))
    monkeypatch.delenv(TRUST_ENV, raising=False)
    return state


@pytest.fixture
def realdata() -> Path:
    """The folder of third-party recordings; skips the test where ../shared is absent."""
    if not REALDATA.is_dir():
        pytest.skip(f"{REALDATA} is absent (third-party recordings live beside the repo, never in it)")
    return REALDATA


@pytest.fixture(scope="session")
def problem() -> dict[str, Any]:
    from ladpipe.artifacts.example import example_problem

    return example_problem(200, seed=3)


@pytest.fixture(scope="session")
def built_policy(problem: dict[str, Any], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small exported policy (SubSamp16 + Ridge on the synthetic problem)."""
    from sklearn.linear_model import Ridge
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import StandardScaler

    from ladpipe.artifacts.example import example_meta
    from ladpipe.artifacts.export import export_policy
    from ladpipe.learn.reducers import SubSample

    pipe = Pipeline(
        [
            ("reduce", SubSample(n_bins=16, n_scan=360)),
            ("scale", StandardScaler()),
            ("model", Ridge(alpha=1.0)),
        ]
    ).fit(problem["X"], problem["y"][:, 0])
    out = tmp_path_factory.mktemp("built") / "assist-policy"
    return export_policy(
        pipe, out, meta=example_meta("SubSamp16", "Ridge", 200, limits=(-0.5, 0.5)), probe=problem["X"][:8]
    )


@pytest.fixture
def policy_dir(built_policy: Path, tmp_path: Path) -> Path:
    """A fresh copy each test may tamper with."""
    return Path(shutil.copytree(built_policy, tmp_path / "assist-policy"))


@pytest.fixture(scope="session")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from ladpipe.sim import simulate_experiment

    out = tmp_path_factory.mktemp("sim")
    simulate_experiment(
        out, minutes=0.2, seed=1, fmt="mcap", plots=False, sessions=["test-C-track2-help"]
    )
    return next(out.glob("test-C-track2-help.*"))


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Slow tests first (a stable sort): with `-n 2 --dist loadfile` the end-to-end files start at once on both
    workers and the many short files fill in behind them, instead of one long file running alone at the end."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
