"""The CLI contract: version, one-line errors with exit 1, usage errors with exit 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from ladpipe import __version__
from ladpipe.cli import main
from ladpipe.errors import DataError, LadpipeError


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "ladpipe.cli", *args], capture_output=True, text=True, check=False
    )


def test_version() -> None:
    proc = run("--version")
    assert proc.returncode == 0
    assert proc.stdout.strip() == f"ladpipe {__version__}"


def test_error_line_names_file_what_and_fix() -> None:
    err = DataError("no messages", path="a.mcap", fix="record something")
    assert err.line() == "a.mcap: no messages (record something)"
    assert isinstance(err, LadpipeError)
    assert LadpipeError("plain").line() == "plain"


def test_ladpipe_error_is_one_line_and_exit_1(tmp_path: Path) -> None:
    proc = run(
        "sync", "--ingested", str(tmp_path), "--out", str(tmp_path / "o"), "--protocol", "no-such-protocol"
    )
    assert proc.returncode == 1
    assert proc.stderr.startswith("error: ")
    assert "no-such-protocol" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert "Traceback" not in proc.stderr


def test_unknown_option_is_usage_error_exit_2() -> None:
    proc = run("ingest", "--no-such-option")
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr


def test_main_maps_errors(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["sync", "--ingested", str(tmp_path), "--protocol", str(tmp_path / "missing.yaml")])
    assert exc.value.code == 1
    assert "missing.yaml" in capsys.readouterr().err
