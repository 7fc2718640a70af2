"""The work ingest overlaps on threads: writer lanes, the background fetch, the early hash, GC off."""

from __future__ import annotations

import gc
import hashlib
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from ladpipe.ingest import digest, ingest_inputs, parquet
from ladpipe.ingest.chunks import background
from ladpipe.ingest.digest import HashCancelledError, Hasher, hash_ahead, sha256_files
from ladpipe.ingest.parquet import WriteQueue
from tests.helpers.logs import messages, store, write_mcap, write_rosbag2


def test_write_queue_keeps_each_key_on_one_lane_in_order() -> None:
    q = WriteQueue(depth=1, lanes=2)
    done: list[tuple[str, int, str]] = []

    def job(key: str, i: int) -> None:
        time.sleep(0.001 * (i % 3))
        done.append((key, i, threading.current_thread().name))

    try:
        q.submit("heavy-a", 100, job, "heavy-a", 0)
        q.submit("heavy-b", 10, job, "heavy-b", 0)  # the emptier lane
        q.submit("light", 1, job, "light", 0)  # lane of heavy-b (fewer bytes so far)
        for i in range(1, 20):
            for key in ("heavy-a", "heavy-b", "light"):
                q.submit(key, 5, job, key, i)
        q.drain()
    finally:
        q.close()
    for key in ("heavy-a", "heavy-b", "light"):
        mine = [(i, name) for k, i, name in done if k == key]
        assert [i for i, _ in mine] == list(range(20))
        assert len({name for _, name in mine}) == 1
    lane = {k: name for k, _, name in done}
    assert lane["heavy-a"] != lane["heavy-b"]
    assert lane["light"] == lane["heavy-b"]


def test_write_queue_raises_a_job_error() -> None:
    q = WriteQueue(lanes=2)

    def boom() -> None:
        raise ValueError("disk full")

    q.submit("k", 1, boom)
    with pytest.raises(ValueError, match="disk full"):
        q.close()


def test_background_order_error_and_early_close() -> None:
    assert list(background(iter(range(50)), depth=2)) == list(range(50))

    def failing() -> Iterator[int]:
        yield 1
        yield 2
        raise RuntimeError("page 3 is damaged")

    got: list[int] = []
    with pytest.raises(RuntimeError, match="damaged"):
        for item in background(failing()):
            got.append(item)
    assert got == [1, 2]

    produced: list[int] = []

    def endless() -> Iterator[int]:
        i = 0
        while True:
            produced.append(i)
            yield i
            i += 1

    it = background(endless(), depth=1)
    assert next(it) == 0
    it.close()  # joins the thread: the generator stops
    n = len(produced)
    time.sleep(0.05)
    assert len(produced) == n < 10


def test_hasher_matches_hashlib_and_stops(tmp_path: Path) -> None:
    a, b, empty = tmp_path / "a.bin", tmp_path / "b.bin", tmp_path / "e.bin"
    a.write_bytes(bytes(range(256)) * 5000)
    b.write_bytes(b"x" * 123_457)
    empty.write_bytes(b"")
    hasher = Hasher([a, tmp_path / "folder", empty], lambda p: [a, b] if p.name == "folder" else [p])
    try:
        assert hasher.digest(0) == hashlib.sha256(a.read_bytes()).hexdigest()
        listing = "".join(
            f"{p.name}\0{hashlib.sha256(p.read_bytes()).hexdigest()}\n" for p in (a, b)
        )
        assert hasher.digest(1) == hashlib.sha256(listing.encode()).hexdigest()
        assert hasher.digest(2) == hashlib.sha256(b"").hexdigest()
    finally:
        hasher.close()
    stop = threading.Event()
    stop.set()
    with pytest.raises(HashCancelledError, match=r"a\.bin"):
        sha256_files([a], stop)


def test_hash_ahead_is_taken_only_for_the_same_unchanged_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    a, b = tmp_path / "a.bin", tmp_path / "b.bin"
    a.write_bytes(b"a" * 300_000)
    b.write_bytes(b"b" * 1000)
    monkeypatch.setattr(digest, "_ahead", {})
    hashed: list[str] = []
    real = digest._sha256_file

    def counted(path: Path, stop: threading.Event | None) -> str:
        hashed.append(f"{threading.current_thread().name}:{path.name}")
        return real(path, stop)

    monkeypatch.setattr(digest, "_sha256_file", counted)
    bag = tmp_path / "bag"  # a ROS 2 bag folder: its storage files are hashed ahead
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    (bag / "bag_0.db3").write_bytes(b"SQLite format 3\0" + b"x" * 100)
    hash_ahead([str(a), str(b), str(tmp_path), str(bag), str(tmp_path / "missing.mcap")])  # a missing path: left out
    assert sorted(Path(k.split("\0")[0]).name for k in digest._ahead) == ["a.bin", "b.bin", "bag_0.db3"]
    assert sha256_files([bag / "bag_0.db3"]) == hashlib.sha256((bag / "bag_0.db3").read_bytes()).hexdigest()
    b.write_bytes(b"B" * 1001)  # changed after it was hashed ahead: hashed again
    assert sha256_files([a]) == hashlib.sha256(a.read_bytes()).hexdigest()
    assert sha256_files([b]) == hashlib.sha256(b.read_bytes()).hexdigest()
    assert sorted(hashed) == [
        "MainThread:b.bin",
        "ladpipe-sha256-ahead:a.bin",
        "ladpipe-sha256-ahead:b.bin",
        "ladpipe-sha256-ahead:bag_0.db3",
    ]
    assert sha256_files([a]) == hashlib.sha256(a.read_bytes()).hexdigest()  # taken once: then hashed here
    assert hashed[-1] == "MainThread:a.bin"


def test_console_script_hashes_the_ingest_inputs_it_names(tmp_path: Path) -> None:
    """The console script's guess at `ladpipe ingest`'s inputs knows every option that takes a value."""
    import typer.main

    from ladpipe import cli, console

    ingest = typer.main.get_command(cli.app).commands["ingest"]  # type: ignore[attr-defined]
    options = [p for p in ingest.params if p.param_type_name == "option"]
    assert options
    takes_value = {name for p in options if not p.is_flag for name in p.opts}
    assert takes_value == set(console.INGEST_VALUE_OPTIONS)
    line = ["a.mcap", "--out", "o", "--strict", "--msg-dir", "m", "b", "--no-progress", "--", "-c.bag"]
    assert console.named_inputs(line) == ["a.mcap", "b", "-c.bag"]


@pytest.mark.parametrize("fmt", ["mcap", "db3"])
def test_bytes_do_not_depend_on_lanes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fmt: str) -> None:
    """One writer thread or three, fetched ahead or not: the same Parquet bytes (many row groups)."""
    monkeypatch.setattr(parquet, "ROW_GROUP_ROWS", 7)
    ts = store()
    msgs = messages(ts, 150)
    log = write_mcap(tmp_path / "s.mcap", ts, msgs) if fmt == "mcap" else write_rosbag2(tmp_path / "s", ts, msgs)
    for lanes in (1, 3):
        monkeypatch.setattr(parquet, "WRITE_LANES", lanes)
        ingest_inputs([log], tmp_path / f"out{lanes}", strict=False, msg_dirs=[], progress=False)
    files = sorted((tmp_path / "out1" / "s").iterdir())
    assert len(files) > 3
    for f in files:
        assert f.read_bytes() == (tmp_path / "out3" / "s" / f.name).read_bytes(), f.name


def test_gc_state_restored(tmp_path: Path) -> None:
    ts = store()
    log = write_mcap(tmp_path / "s.mcap", ts, messages(ts, 20))
    assert gc.isenabled()
    ingest_inputs([log], tmp_path / "a", strict=False, msg_dirs=[], progress=False)
    assert gc.isenabled()
    gc.disable()
    try:
        ingest_inputs([log], tmp_path / "b", strict=False, msg_dirs=[], progress=False)
        assert not gc.isenabled()
    finally:
        gc.enable()
