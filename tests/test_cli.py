"""The CLI contract: version, one-line errors with exit 1, usage errors with exit 2."""

from __future__ import annotations

import json
import os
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


@pytest.mark.parametrize("preset", [None, "2"])
def test_ingest_loads_numpy_with_one_blas_thread(preset: str | None) -> None:
    """Ingest and inspect do no linear algebra: numpy's OpenBLAS threads would only spin (a user's value wins)."""
    import os

    code = (
        "import os; from ladpipe.blas import OPENBLAS_ONLY, pin_blas_threads; pin_blas_threads(OPENBLAS_ONLY); "
        "import numpy, threadpoolctl; "
        "n = max(p['num_threads'] for p in threadpoolctl.threadpool_info() if p['internal_api'] == 'openblas'); "
        "print(os.environ['OPENBLAS_NUM_THREADS'], n)"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    if preset is not None:
        env["OPENBLAS_NUM_THREADS"] = preset
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    value, threads = proc.stdout.split()
    assert value == (preset or "1")
    if preset is None:
        assert threads == "1"


RESULT_COMMANDS = ("ingest", "sync", "dataset", "sweep", "train", "verify", "report", "trials")


@pytest.mark.parametrize(
    "command", [*RESULT_COMMANDS, "simulate", "keygen", "sign", "release", "replay", "export lerobot"]
)
def test_help_has_an_example_and_plain_metavars(command: str) -> None:
    proc = subprocess.run([sys.executable, "-m", "ladpipe.cli", *command.split(), "--help"], capture_output=True,
                          text=True, check=False, env={**os.environ, "COLUMNS": "200"})
    assert proc.returncode == 0, proc.stderr
    assert f"Example: ladpipe {command}" in proc.stdout
    for odd in ("<bool>", "<path>", "<list[", "<str>", "<int>", "<float>"):
        assert odd not in proc.stdout, (odd, proc.stdout)
    assert ("--json" in proc.stdout) == (command in RESULT_COMMANDS or command == "replay")


def test_verify_json(built_policy: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        main(["verify", str(built_policy), "--json", "--allow-unsigned"])
    assert done.value.code == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["ok"] is True and doc["name"] == "assist-policy" and doc["signature_checked"] is False
    assert doc["files"] >= 1 and doc["content_hash"].startswith("sha256:")


def test_shell_completion_completes_commands() -> None:
    env = {**os.environ, "COMP_WORDS": "ladpipe export l", "COMP_CWORD": "2", "_LADPIPE_COMPLETE": "complete_bash"}
    proc = subprocess.run([sys.executable, "-c", "from ladpipe.cli import main; main()"], capture_output=True,
                          text=True, check=False, env=env)
    assert proc.stdout.split() == ["lerobot"], proc.stderr
    helped = subprocess.run([sys.executable, "-m", "ladpipe.cli", "--help"], capture_output=True, text=True,
                            check=False, env={**os.environ, "COLUMNS": "200"})
    assert "--install-completion" in helped.stdout  # typer writes the shell's script (it detects the shell)


@pytest.fixture(scope="module")
def built_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small 2019-protocol dataset (two training courses, a test course) built as `ladpipe dataset` does."""
    import yaml

    from ladpipe.dataset import build_dataset
    from ladpipe.protocol import PIPELINES_DIR, load_protocol
    from ladpipe.sync import sync_all
    from tests.helpers.ingested import SessionSpec, write_session

    root = tmp_path_factory.mktemp("train-protocol")
    doc = yaml.safe_load((PIPELINES_DIR / "generalisation-2019.yaml").read_text(encoding="utf-8"))
    doc["alignment"] = {"delay_ms": 250.0}  # fixed: no estimate to wait for on these short sessions
    (root / "protocol.yaml").write_text(yaml.safe_dump(doc), encoding="utf-8")
    protocol = load_protocol(root / "protocol.yaml")
    for spec in (SessionSpec(name="train-A", course="A", seconds=8.0), SessionSpec(name="train-B", course="B",
                 seconds=8.0), SessionSpec(name="test-C", course="C", role="test", track="1", seconds=6.0)):
        write_session(root / "ing", spec)
    sync_all(root / "ing", root / "synced", protocol)
    return build_dataset(root / "synced", root / "dataset", protocol)


def test_train_takes_the_protocol_from_the_dataset(built_dataset: Path, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """`train` needs no --protocol (params.yaml's protocol is not asked); --protocol names the dataset's file
    as for `sync` and `dataset`, and another protocol is one line, exit 1."""
    params = tmp_path / "params.yaml"
    params.write_text("protocol: one-shot-2016\nsweep: {trials: 2, startup_trials: 1}\n")
    base = ["train", "--dataset", str(built_dataset), "--params", str(params), "--sweep-dir", str(tmp_path / "none"),
            "--reducer", "SubSamp16", "--model", "Ridge", "--json"]
    for i, extra in enumerate(([], ["--protocol", "generalisation-2019"])):
        with pytest.raises(SystemExit) as done:
            main([*base, "--out", str(tmp_path / f"policy{i}"), *extra])
        assert done.value.code == 0, capsys.readouterr().err
        assert json.loads(capsys.readouterr().out)["name"] == "assist-policy"
        manifest = json.loads((tmp_path / f"policy{i}" / "manifest.json").read_text(encoding="utf-8"))
        assert manifest["protocol"]["name"] == "generalisation-2019"
    with pytest.raises(SystemExit) as done:
        main([*base, "--out", str(tmp_path / "refused"), "--protocol", "one-shot-2016"])
    err = capsys.readouterr().err
    assert done.value.code == 1 and err.startswith("error: ") and len(err.strip().splitlines()) == 1, err
    assert "built with protocol 'generalisation-2019' version 1, not 'one-shot-2016'" in err and "--protocol" in err
    assert not (tmp_path / "refused" / "manifest.json").exists()


def test_python_dash_m_is_the_console_script(tmp_path: Path) -> None:
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "ladpipe", "verify", str(tmp_path / "none"), "--allow-unsigned"],
                          capture_output=True, text=True, check=False)
    assert done.returncode == 1 and done.stderr.startswith("error: ") and "Traceback" not in done.stderr, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
