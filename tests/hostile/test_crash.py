"""Crashes between every write and rename, N writers into one --out, and outputs that cannot be written."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pyarrow.parquet as pq
import pytest

import ladpipe.io
from ladpipe.cli import main
from ladpipe.errors import DataError
from ladpipe.ingest import ingest_inputs
from ladpipe.sync.ingested import find_sessions
from tests.helpers.logs import messages, store, write_mcap
from tests.helpers.paths import REPO

_CRASH = """
import os, pathlib, sys
k, when = int(sys.argv[1]), sys.argv[2]
calls = [0]
def wrap(orig):
    def renamed(self, target):
        calls[0] += 1
        if calls[0] == k and when == "before":
            os._exit(137)
        out = orig(self, target)
        if calls[0] == k and when == "after":
            os._exit(137)
        return out
    return renamed
pathlib.Path.rename = wrap(pathlib.Path.rename)
pathlib.Path.replace = wrap(pathlib.Path.replace)
from ladpipe.cli import main
main(["ingest", sys.argv[3], "--out", sys.argv[4], "--no-progress"])
"""


OWN_ROOT = sorted([ladpipe.io.MARKER, ".s.lock", "s"])  # the marker, session s's lock file, session s


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, *args], check=False, capture_output=True, text=True, env=env, timeout=120)


def _cli(argv: list[str]) -> int:
    """``ladpipe ARGV`` in this process: its exit code."""
    try:
        main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0


def _committed_ok(out: Path, counts: dict[str, int]) -> None:
    """Exactly one session, complete: every topic's file readable with its recorded count."""
    [session] = find_sessions(out)
    doc = json.loads((session.folder / "ingest.json").read_text())
    for topic, t in doc["topics"].items():
        assert pq.read_metadata(session.folder / t["file"]).num_rows == t["count"] == counts[topic]


@pytest.fixture(scope="module")
def small_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    ts = store()
    return write_mcap(tmp_path_factory.mktemp("log") / "s.mcap", ts, messages(ts, 30))


def test_crash_at_every_rename_leaves_the_good_session_and_a_rerun_cleans_up(
    small_log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, tally: Counter[str]
) -> None:
    out = tmp_path / "out"
    [good] = ingest_inputs([small_log], out, strict=False, msg_dirs=[], progress=False)
    counts = {t: v["count"] for t, v in json.loads((good.out_dir / "ingest.json").read_text())["topics"].items()}
    monkeypatch.setattr(ladpipe.io, "STALE_AFTER_S", 0.0)  # the crashed writers are dead: no grace needed
    for k in (1, 2, 3):
        for when in ("before", "after"):
            tally["cases tried"] += 1
            done = _run("-c", _CRASH, str(k), when, str(small_log), str(out))
            crashed = done.returncode == 137
            assert crashed or done.returncode == 0, done.stderr
            assert "Traceback" not in done.stderr
            tally["tracebacks"] += "Traceback" in done.stderr
            _committed_ok(out, counts)  # sync sees exactly the good session, never the hidden one
            ingest_inputs([small_log], out, strict=False, msg_dirs=[], progress=False)
            assert sorted(p.name for p in out.iterdir()) == OWN_ROOT, f"left over after crash {k} {when}"
            _committed_ok(out, counts)


def test_sync_reads_only_committed_folders(small_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    with pytest.raises(DataError):
        find_sessions(out)
    ingest_inputs([small_log], out, strict=False, msg_dirs=[], progress=False)
    hidden = out / ".s.x1y2.tmp"
    hidden.mkdir()
    (hidden / "ingest.json").write_text((out / "s" / "ingest.json").read_text())
    assert [s.folder.name for s in find_sessions(out)] == ["s"]


def test_concurrent_writers_into_one_out_never_fail(small_log: Path, tmp_path: Path, tally: Counter[str]) -> None:
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    run = "import sys; from ladpipe.cli import main; main(sys.argv[1:])"
    cmd = [sys.executable, "-c", run, "ingest", str(small_log), "--out", str(out), "--no-progress"]
    for _round in range(3):
        procs = [subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True) for _ in range(4)]
        for p in procs:
            _, err = p.communicate(timeout=120)
            tally["cases tried"] += 1
            tally["tracebacks"] += "Traceback" in err
            assert p.returncode == 0, err
    assert sorted(p.name for p in out.iterdir()) == OWN_ROOT
    [session] = find_sessions(out)
    assert json.loads((session.folder / "ingest.json").read_text())["complete"] is True


def test_two_logs_naming_one_session_is_an_error_unless_replaced(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ts = store()
    a = write_mcap((tmp_path / "a").mkdir() or tmp_path / "a" / "run.mcap", ts, messages(ts, 10))
    b = write_mcap((tmp_path / "b").mkdir() or tmp_path / "b" / "run.mcap", ts, messages(ts, 12, seed=1))
    out = tmp_path / "out"
    assert _cli(["ingest", str(a), "--out", str(out), "--no-progress"]) == 0
    assert _cli(["ingest", str(a), "--out", str(out), "--no-progress"]) == 0  # the same log again: fine
    capsys.readouterr()
    assert _cli(["ingest", str(b), "--out", str(out), "--no-progress"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "--replace" in err and len(err.splitlines()) == 1
    assert json.loads((out / "run" / "ingest.json").read_text())["source"]["path"] == str(a)
    assert _cli(["ingest", str(b), "--out", str(out), "--no-progress", "--replace"]) == 0
    assert json.loads((out / "run" / "ingest.json").read_text())["source"]["path"] == str(b)


@pytest.mark.parametrize("where", ["is-a-file", "under-a-file"])
def test_unwritable_outputs_are_one_line(
    small_log: Path, tmp_path: Path, where: str, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    blocker = tmp_path / "blocker"
    blocker.write_text("x")
    target = blocker if where == "is-a-file" else blocker / "sub"
    for argv in (
        ["ingest", str(small_log), "--out", str(target)],
        ["keygen", str(target / "k.pem")],
    ):
        tally["cases tried"] += 1
        code = _cli([*argv, "--no-progress"] if argv[0] == "ingest" else argv)
        err = capsys.readouterr().err.strip()
        assert code == 1 and err.startswith("error: ") and len(err.splitlines()) == 1, err
        tally["clean errors"] += 1
