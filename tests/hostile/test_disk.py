"""A disk that takes no more bytes, at every stage: one line naming the output, exit 1, the earlier output kept.

The stages run as the console script does, in a child process whose file-size limit (``RLIMIT_FSIZE``) makes
every write past a few KiB fail as a full disk does, whatever library writes it (pyarrow, zipfile, plain
Python); a second case makes the write of a JSON file fail with ``ENOSPC`` itself.
"""

from __future__ import annotations

import errno
import hashlib
import os
import resource
import signal
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from ladpipe.cli import main
from ladpipe.dataset import build_dataset
from ladpipe.ingest import ingest_inputs
from ladpipe.protocol import load_protocol
from ladpipe.sync import sync_all
from tests.helpers.ingested import SessionSpec, write_session
from tests.helpers.logs import messages, store, write_mcap
from tests.helpers.paths import REPO

LIMIT = 4096


def _full_disk() -> None:
    """In the child: a write past ``LIMIT`` bytes fails with EFBIG (the signal it would raise is ignored)."""
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT, LIMIT))


def _ladpipe(*argv: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO), "PYTHONDONTWRITEBYTECODE": "1"}
    run = "import sys; from ladpipe.cli import main; main(sys.argv[1:])"
    return subprocess.run(
        [sys.executable, "-c", run, *argv], check=False, capture_output=True, text=True, env=env, timeout=120,
        preexec_fn=_full_disk,
    )


def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def stages(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A log, its ingest, hand-built ingested sessions, their sync and dataset: each stage's input and a
    good earlier output the failing rerun must leave as it was."""
    root = tmp_path_factory.mktemp("disk")
    ts = store()
    write_mcap(root / "s.mcap", ts, messages(ts, 40))
    ingest_inputs([root / "s.mcap"], root / "ingested", strict=False, msg_dirs=[], progress=False)
    for spec in (SessionSpec(name="train-A", course="A", seconds=6.0),
                 SessionSpec(name="test-C", course="C", role="test", track="1", seconds=6.0)):
        write_session(root / "ing", spec)
    protocol = load_protocol("generalisation-2019")
    sync_all(root / "ing", root / "synced", protocol)
    build_dataset(root / "synced", root / "dataset", protocol)
    return root


CASES = {
    "ingest": lambda r: ["ingest", str(r / "s.mcap"), "--out", str(r / "ingested"), "--no-progress"],
    "sync": lambda r: ["sync", "--ingested", str(r / "ing"), "--out", str(r / "synced")],
    "dataset": lambda r: ["dataset", "--synced", str(r / "synced"), "--out", str(r / "dataset")],
    "export lerobot": lambda r: ["export", "lerobot", str(r / "dataset"), str(r / "lerobot")],
}


@pytest.mark.parametrize("stage", list(CASES))
def test_a_full_disk_is_one_line_naming_the_output(stages: Path, stage: str, tally: Counter[str]) -> None:
    argv = CASES[stage](stages)
    out = Path(argv[argv.index("--out") + 1]) if "--out" in argv else Path(argv[-1])
    before = _digest(out) if out.exists() else {}
    tally["cases tried"] += 1
    done = _ladpipe(*argv)
    err = done.stderr.strip()
    tally["tracebacks"] += "Traceback" in err
    assert done.returncode == 1, err
    assert err.startswith(f"error: {out}") and len(err.splitlines()) == 1, err
    assert "File too large" in err and "free space" in err, err
    tally["clean errors"] += 1
    assert (_digest(out) if out.exists() else {}) == before  # the earlier output is whole, nothing half-written
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]  # no temporary left


def test_enospc_writing_json_is_one_line(
    stages: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    """The write of ``ingest.json`` fails with errno 28, as on a full disk, with no file name attached."""
    real = Path.write_text

    def full(self: Path, data: str, *args: object, **kwargs: object) -> int:
        if self.name.startswith(".ingest.json."):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(self, data, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(Path, "write_text", full)
    out = stages / "ingested-enospc"
    tally["cases tried"] += 1
    with pytest.raises(SystemExit) as exc:
        main(["ingest", str(stages / "s.mcap"), "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 1 and len(err.splitlines()) == 1, err
    assert err.startswith("error: ") and "ingest.json" in err and "No space left on device" in err, err
    tally["clean errors"] += 1
    assert not (out / "s").exists()  # no session folder claims to be complete


def test_an_io_error_reading_an_input_is_one_line_naming_it(
    stages: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    """An ``OSError`` that no stage turned into its own error (a failing disk: EIO) reaches the CLI boundary as
    one line naming its file."""
    import ladpipe.ingest.api

    log = stages / "s.mcap"

    def failing(*args: object, **kwargs: object) -> None:
        raise OSError(errno.EIO, os.strerror(errno.EIO), str(log))

    monkeypatch.setattr(ladpipe.ingest.api, "ingest_inputs", failing)
    tally["cases tried"] += 1
    with pytest.raises(SystemExit) as exc:
        main(["ingest", str(log), "--out", str(stages / "eio"), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 1 and len(err.splitlines()) == 1, err
    assert err == f"error: {log}: Input/output error (check the path and the disk)", err
    tally["clean errors"] += 1
