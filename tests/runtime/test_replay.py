"""Replay a simulated session through an exported policy, as the chair would, from the CLI too."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ladpipe.cli import main
from ladpipe.errors import FormatError
from ladpipe.runtime.replay import replay_log


def test_replay_reports_ticks_rmse_fallbacks_and_latency(built_policy: Path, sim_log: Path) -> None:
    result = replay_log(built_policy, sim_log, allow_unsigned=True)
    assert result["ticks"] > 20
    assert result["assisted"] + sum(result["fallbacks"].values()) == result["ticks"]
    assert result["assisted"] > 0
    rmse = result["rmse"]["assist_ang"]
    assert rmse["n"] > 0 and rmse["all"] is not None and rmse["all"] >= 0
    lat = result["latency_ms"]
    assert 0 < lat["p50"] <= lat["p90"] <= lat["p99"] <= lat["max"]
    lo, hi = result["predictions"]["assisted_angular_range"]
    assert -0.5 <= lo <= hi <= 0.5  # the policy's own commands respect the manifest's limits


def test_cli_replay_json(built_policy: Path, sim_log: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        main(["replay", str(built_policy), str(sim_log), "--json", "--allow-unsigned"])
    assert done.value.code in (0, None)
    doc = json.loads(capsys.readouterr().out)
    assert doc["artifact"]["name"] == "assist-policy" and doc["ticks"] > 20


def test_replay_of_a_missing_log_is_one_clear_error(built_policy: Path, tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="log not found"):
        replay_log(built_policy, tmp_path / "nope.mcap", allow_unsigned=True)
