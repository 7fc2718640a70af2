"""Nothing deleted, nothing swapped (issue #28, items 1 and 5): every command writes only inside an output it
owns, names from inputs stay one path component, two ingests of one session never silently become one, and a
killed sweep takes its workers with it.

Each refusal must be one ``error:`` line and exit 1, and every file outside the output (a victim folder beside
it, the inputs, the other sessions) must be byte-identical afterwards.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import psutil
import pytest
import yaml

from ladpipe.cli import main
from ladpipe.io import MARKER, MARKER_TEXT, exclusive, owned_dir
from ladpipe.sync.ingested import find_sessions
from tests.helpers.ingested import SessionSpec, write_session
from tests.helpers.logs import messages, store, write_mcap
from tests.helpers.paths import REPO

_ENV = {**os.environ, "PYTHONPATH": str(REPO)}
_CLI = "import sys; from ladpipe.cli import main; main(sys.argv[1:])"


def _tree(root: Path) -> dict[str, bytes | None]:
    """Every path under ``root`` (itself included): a file's bytes, None for a folder; what a test compares."""
    if not root.exists():
        return {}
    out: dict[str, bytes | None] = {".": None}
    for p in sorted(root.rglob("*")):
        out[p.relative_to(root).as_posix()] = p.read_bytes() if p.is_file() else None
    return out


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str], tally: Counter[str]) -> tuple[int, str]:
    """``ladpipe ARGV`` in this process: its exit code and stderr; any escaping exception is a traceback."""
    tally["cases tried"] += 1
    capsys.readouterr()
    try:
        main(argv)
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    except BaseException:
        tally["tracebacks"] += 1
        raise
    return code, capsys.readouterr().err


def _refused(code: int, err: str, tally: Counter[str], *needles: str) -> str:
    """Assert one clean error line (exit 1) holding every needle; returns the line."""
    line = err.strip()
    assert code == 1, err
    assert "Traceback" not in err and len(line.splitlines()) == 1 and line.startswith("error: "), err
    for needle in needles:
        assert needle in line, line
    tally["clean errors"] += 1
    return line


def _unchanged(before: dict[str, bytes | None], root: Path, tally: Counter[str]) -> None:
    """Assert ``root``'s tree is as it was (counted as a damaged output otherwise)."""
    after = _tree(root)
    tally["damaged outputs"] += after != before
    assert after == before, f"{root} changed"


def _two_logs(root: Path, n: int) -> tuple[Path, Path]:
    """Two different logs of about ``n`` ticks, both named ``run.mcap`` (so both are session ``run``)."""
    ts = store()
    a = write_mcap((root / "a").mkdir() or root / "a" / "run.mcap", ts, messages(ts, n))
    b = write_mcap((root / "b").mkdir() or root / "b" / "run.mcap", ts, messages(ts, n + 10, seed=1))
    return a, b


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return _two_logs(tmp_path_factory.mktemp("logs"), 30)


@pytest.fixture(scope="module")
def long_logs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Long enough that two ingests started together overlap (with 30 ticks the first is done first)."""
    return _two_logs(tmp_path_factory.mktemp("long"), 3000)


@pytest.fixture
def world(tmp_path: Path, logs: tuple[Path, Path]) -> dict[str, Path]:
    """An ingest root holding session ``keep``, a victim folder beside it, and a user's folder with a thesis."""
    out = tmp_path / "out"
    manifest = tmp_path / "keep.yaml"
    manifest.write_text(yaml.safe_dump([_entry("keep", logs[0])]))
    assert main_ok(["ingest", str(manifest), "--out", str(out), "--no-progress"])
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "notes.txt").write_text("three years of notes\n")
    user = tmp_path / "my-folder"
    user.mkdir()
    (user / "thesis.tex").write_text("\\documentclass{book}\n")
    return {"root": tmp_path, "out": out, "victim": victim, "user": user, "log": logs[0]}


def main_ok(argv: list[str]) -> bool:
    try:
        main(argv)
    except SystemExit as exc:
        return not exc.code
    return True


def _entry(sid: object, log: Path) -> dict[str, object]:
    return {"id": sid, "log": str(log), "course": "A", "day": 1, "driver": "d", "demonstrator": "e", "role": "train"}


@pytest.mark.parametrize("sid", ["../victim", "ABSOLUTE", ".", "", "..", "a/b", ".hidden", "-rf", "x" * 101])
def test_session_ids_that_are_not_one_name_are_refused_before_anything_is_touched(
    world: dict[str, Path], sid: str, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    root = world["root"]
    sid = str(world["victim"]) if sid == "ABSOLUTE" else sid
    manifest = root / "sessions.yaml"
    manifest.write_text(yaml.safe_dump([_entry(sid, world["log"])]))
    before = _tree(root)
    code, err = _cli(["ingest", str(manifest), "--out", str(world["out"]), "--no-progress"], capsys, tally)
    _refused(code, err, tally, str(manifest), "id", "letters, digits")
    _unchanged(before, root, tally)  # the victim beside out, out itself and its session keep


def test_a_log_whose_name_is_not_one_name_is_refused(
    world: dict[str, Path], capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    hidden = world["root"] / ".hidden.mcap"
    hidden.write_bytes(world["log"].read_bytes())
    before = _tree(world["out"])
    code, err = _cli(["ingest", str(hidden), "--out", str(world["out"]), "--no-progress"], capsys, tally)
    _refused(code, err, tally, "session", "'.hidden'")
    _unchanged(before, world["out"], tally)


def _ingested(root: Path, name: str = "s1") -> Path:
    write_session(root, SessionSpec(name=name, seconds=5.0))
    return root


@pytest.mark.parametrize(
    "stage",
    ["ingest", "sync", "dataset", "sweep", "train", "report", "lerobot", "symlink", "legacy-ingest", "bad-marker"],
)
def test_an_out_that_ladpipe_did_not_write_is_refused(
    world: dict[str, Path], stage: str, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    root, user = world["root"], world["user"]
    ingested = _ingested(root / "ing")
    dataset = root / "dataset"
    dataset.mkdir()
    out = user
    if stage == "symlink":
        out = root / "link"
        out.symlink_to(user, target_is_directory=True)
    elif stage == "legacy-ingest":  # what an earlier ladpipe wrote: sessions, no marker
        out = root / "old-ingested"
        _ingested(out, "old")
    elif stage == "bad-marker":  # a marker file that is not ladpipe's
        (user / MARKER).write_text("mine\n")
    argv = {
        "ingest": ["ingest", str(world["log"]), "--out", str(out), "--no-progress"],
        "sync": ["sync", "--ingested", str(ingested), "--out", str(out)],
        "dataset": ["dataset", "--synced", str(root / "synced"), "--out", str(out)],
        "sweep": ["sweep", "--dataset", str(dataset), "--out", str(out), "--params", str(REPO / "params.yaml")],
        "train": ["train", "--dataset", str(dataset), "--out", str(out), "--params", str(REPO / "params.yaml")],
        "report": ["report", "--out", str(out), "--params", str(REPO / "params.yaml")],
        "lerobot": ["export", "lerobot", str(dataset), str(out)],
    }.get(stage, ["ingest", str(world["log"]), "--out", str(out), "--no-progress"])
    before = _tree(root)
    code, err = _cli(argv, capsys, tally)
    line = _refused(code, err, tally, "ladpipe did not write", "delete this one yourself")
    assert str(out) in line
    _unchanged(before, root, tally)


@pytest.mark.parametrize("case", ["sync-into-input", "sync-inside-input", "ingest-over-logs", "dataset-into-input",
                                  "train-over-project", "lerobot-into-input", "sweep-inside-input"])
def test_an_out_that_is_holds_or_lies_inside_an_input_is_refused(
    world: dict[str, Path], case: str, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    root = world["root"]
    ingested = world["out"]  # marked: ladpipe's, yet an input here
    project = root / "project"
    dataset = project / "data" / "dataset"
    dataset.mkdir(parents=True)
    (project / "params.yaml").write_text((REPO / "params.yaml").read_text())
    argv, how = {
        "sync-into-input": (["sync", "--ingested", str(ingested), "--out", str(ingested)], "is the input"),
        "sync-inside-input": (["sync", "--ingested", str(ingested), "--out", str(ingested / "keep")], "lies inside"),
        "ingest-over-logs": (["ingest", str(world["log"]), "--out", str(world["log"].parent), "--no-progress"],
                             "holds the input"),
        "dataset-into-input": (["dataset", "--synced", str(dataset), "--out", str(dataset)], "is the input"),
        "train-over-project": (["train", "--dataset", str(dataset), "--out", str(project), "--params",
                                str(project / "params.yaml")], "holds the input"),
        "lerobot-into-input": (["export", "lerobot", str(dataset), str(dataset)], "is the input"),
        "sweep-inside-input": (["sweep", "--dataset", str(dataset), "--out", str(dataset / "sweep"), "--params",
                                str(project / "params.yaml")], "lies inside"),
    }[case]
    before, logs_before = _tree(root), _tree(world["log"].parent)
    code, err = _cli(argv, capsys, tally)
    _refused(code, err, tally, how, "apart from the inputs")
    _unchanged(before, root, tally)
    _unchanged(logs_before, world["log"].parent, tally)


def test_an_ingest_json_session_that_is_a_path_cannot_make_sync_write_outside(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    ingested = _ingested(tmp_path / "deep" / "ing")
    doc_path = ingested / "s1" / "ingest.json"
    doc = json.loads(doc_path.read_text())
    doc["session"] = "../../x"
    doc_path.write_text(json.dumps(doc))
    before = _tree(tmp_path)
    out = tmp_path / "deep" / "synced"
    code, err = _cli(["sync", "--ingested", str(ingested), "--out", str(out)], capsys, tally)
    _refused(code, err, tally, str(doc_path), "'../../x'", "not one plain name")
    _unchanged(before, tmp_path, tally)


def test_outputs_ladpipe_wrote_are_replaced_and_empty_or_new_ones_taken(
    world: dict[str, Path], capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    """Reruns over a stage's own output (what dvc and the e2e tests do) and an empty folder both succeed."""
    root = world["root"]
    ingested = _ingested(root / "ing")
    empty = root / "empty"
    empty.mkdir()
    for out in (empty, empty, root / "new" / "synced"):
        code, err = _cli(["sync", "--ingested", str(ingested), "--out", str(out)], capsys, tally)
        assert code == 0, err
        assert (out / MARKER).read_bytes() == MARKER_TEXT and (out / "s1.parquet").is_file()
    second = root / "b.yaml"
    second.write_text(yaml.safe_dump([_entry("other", world["log"])]))
    code, err = _cli(["ingest", str(second), "--out", str(world["out"]), "--no-progress"], capsys, tally)
    assert code == 0, err
    assert [s.name for s in find_sessions(world["out"])] == ["keep", "other"]  # the root keeps every session


def _ingest(log: Path, out: Path) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-c", _CLI, "ingest", str(log), "--out", str(out), "--no-progress"]
    return subprocess.Popen(cmd, env=_ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_two_ingests_of_different_logs_under_one_session_never_lose_one_silently(
    tmp_path: Path, long_logs: tuple[Path, Path], tally: Counter[str]
) -> None:
    """Started together: one commits, the other says so in one line (it waited for the first's lock).

    Before the lock both exited 0 and one log's data was gone, in each of 3 rounds.
    """
    logs = long_logs
    counts = {}
    for log in logs:
        probe = tmp_path / f"probe-{log.parent.name}"
        assert main_ok(["ingest", str(log), "--out", str(probe), "--no-progress"])
        counts[str(log)] = json.loads((probe / "run" / "ingest.json").read_text())["topics"]
    for k in range(3):
        out = tmp_path / f"out{k}"
        procs = [_ingest(log, out) for log in logs]
        done = [(p.wait(timeout=120), *p.communicate()) for p in procs]
        tally["cases tried"] += 2
        tally["tracebacks"] += sum("Traceback" in err for _, _, err in done)
        assert sorted(code for code, _, _ in done) == [0, 1], done
        winner = next(log for log, (code, _, _) in zip(logs, done, strict=True) if code == 0)
        [err] = [err for code, _, err in done if code == 1]
        _refused(1, "\n".join(x for x in err.splitlines() if not x.startswith("waiting: ")), tally,
                 "already ingested from another log", "--replace")
        doc = json.loads((out / "run" / "ingest.json").read_text())
        assert doc["source"]["path"] == str(winner) and doc["topics"] == counts[str(winner)]


def test_a_second_ingest_of_a_session_waits_for_the_first(
    tmp_path: Path, logs: tuple[Path, Path], tally: Counter[str]
) -> None:
    out = owned_dir(tmp_path / "out")
    tally["cases tried"] += 1
    with exclusive(out / ".run.lock", what="session 'run'"):  # as a first ingest of session run holds it
        proc = _ingest(logs[0], out)
        time.sleep(3.0)
        assert proc.poll() is None, proc.communicate()
        assert not (out / "run").exists()
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0 and err.startswith("waiting: ") and "session 'run'" in err, err
    assert json.loads((out / "run" / "ingest.json").read_text())["complete"] is True


_SWEEP = """
import sys
from pathlib import Path
from tests.helpers.datasets import make_dataset
from ladpipe.learn.config import SweepParams
from ladpipe.learn.sweep import sweep_dataset
long = SweepParams(trials=100_000, seconds=60.0, trial_seconds=60.0, startup_trials=2, bootstrap=50,
                   baseline_reducer="SubSamp4", baseline_model="LR")
sweep_dataset(make_dataset(), Path(sys.argv[1]), long, ["SubSamp4", "FullScan"], ["Ridge"], jobs=2, progress=False)
"""


def _alive(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def test_a_killed_sweep_takes_its_workers_with_it(tmp_path: Path, tally: Counter[str]) -> None:
    tally["cases tried"] += 1
    sweep = subprocess.Popen([sys.executable, "-c", _SWEEP, str(tmp_path / "sweep")], env=_ENV,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    parent = psutil.Process(sweep.pid)
    workers: list[psutil.Process] = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and sweep.poll() is None:  # both workers inside a cell's tuning
            workers = [p for p in parent.children() if "popen_loky" in " ".join(p.cmdline())]
            if len(workers) == 2 and all(p.cpu_times().user > 3.0 for p in workers):
                break
            time.sleep(0.2)
        assert len(workers) == 2 and sweep.poll() is None, sweep.communicate()
        sweep.send_signal(signal.SIGKILL)
        sweep.wait(timeout=10)
        gone_by = time.monotonic() + 5.0
        while time.monotonic() < gone_by and any(_alive(p.pid) for p in workers):
            time.sleep(0.1)
        left = [p.pid for p in workers if _alive(p.pid)]
        tally["orphaned workers"] += len(left)
        assert not left, f"workers {left} outlived the killed sweep"
        assert not list((tmp_path / "sweep" / "cells").glob("*.json"))  # no cell record after the kill
    finally:
        sweep.kill()
        for p in workers:
            if _alive(p.pid):
                p.kill()


@pytest.mark.parametrize("content", ["own", "other", "link"])
def test_the_artifact_verifier_allows_the_marker_and_only_with_its_own_bytes(
    policy_dir: Path, content: str, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    """The marker is the one file outside the manifest an artifact may hold: its fixed bytes, in a regular file
    (a link is refused, as for every file of an artifact)."""
    marker = policy_dir / MARKER
    assert marker.read_bytes() == MARKER_TEXT  # export wrote it
    if content == "other":
        marker.write_bytes(b"import os\n")
    elif content == "link":
        real = policy_dir.parent / "marker-copy"
        real.write_bytes(MARKER_TEXT)
        marker.unlink()
        marker.symlink_to(real)
    code, err = _cli(["verify", str(policy_dir), "--allow-unsigned"], capsys, tally)
    if content != "own":
        _refused(code, err, tally, f"unlisted file '{MARKER}'")
    else:
        assert code == 0, err


def test_simulate_never_writes_into_a_users_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    """`ladpipe simulate OUT_DIR` writes sessions.yaml and logs: into a folder ladpipe did not write, never (a
    lab's own recordings and their sessions.yaml stay as they are); into its own output, again."""
    mine = tmp_path / "recordings"
    mine.mkdir()
    (mine / "sessions.yaml").write_text("- {id: my-run, log: my-run.bag}\n")
    (mine / "my-run.bag").write_bytes(b"#ROSBAG V2.0\n")
    before = _tree(mine)
    args = ["--minutes", "0.05", "--tests-only", "--no-plots", "--jobs", "1"]
    code, err = _cli(["simulate", str(mine), *args], capsys, tally)
    _refused(code, err, tally, str(mine), "ladpipe did not write")
    _unchanged(before, mine, tally)
    out = tmp_path / "sim"
    for _ in range(2):  # its own output it may write again
        code, err = _cli(["simulate", str(out), *args], capsys, tally)
        assert code == 0, err
    assert (out / "sessions.yaml").exists() and (out / MARKER).exists()
