"""Replay of hostile logs: one without the protocol's topics, and one cut short."""

from __future__ import annotations

from pathlib import Path

import pytest

from ladpipe.cli import main
from ladpipe.errors import DataError
from ladpipe.replay import replay_log
from tests.helpers.logs import messages, store, write_mcap


def test_log_without_the_protocols_topics_is_an_error(
    built_policy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 18: it exited 0 with "ticks: 0"."""
    ts = store()
    log = write_mcap(tmp_path / "odom.mcap", ts, [m for m in messages(ts, 40) if m[0] == "/odom"])
    with pytest.raises(DataError, match="no tick to replay"):
        replay_log(built_policy, log, allow_unsigned=True)
    with pytest.raises(SystemExit) as exc:
        main(["replay", str(built_policy), str(log), "--allow-unsigned"])
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 1 and err.startswith("error: ") and len(err.splitlines()) == 1


def test_truncated_mcap_replays_what_ingest_would_salvage(built_policy: Path, sim_log: Path, tmp_path: Path) -> None:
    """Issue 18: a cut MCAP failed with a record-length error instead of replaying its complete messages."""
    data = sim_log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 3 // 4])
    whole = replay_log(built_policy, sim_log, allow_unsigned=True)
    part = replay_log(built_policy, cut, allow_unsigned=True)
    assert 0 < part["ticks"] < whole["ticks"]
