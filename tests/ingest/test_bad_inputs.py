"""Truncated logs, corrupt chunks, strict mode, and inputs that are not logs at all."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from ladpipe.cli import main
from ladpipe.errors import FormatError, UsageError
from ladpipe.ingest import ingest_inputs
from ladpipe.sessions import Session, write_sessions
from tests.helpers.logs import messages, store, write_bag, write_mcap, write_rosbag2


def _ingest(log: Path, out: Path, *, strict: bool = False) -> dict[str, object]:
    [r] = ingest_inputs([log], out, strict=strict, msg_dirs=[], progress=False)
    return dict(json.loads((r.out_dir / "ingest.json").read_text()))


@pytest.mark.parametrize("fmt", ["mcap", "bag"])
@pytest.mark.parametrize("keep", [0.5, 0.93])
def test_truncated_keeps_complete_messages(
    tmp_path: Path, fmt: str, keep: float, capsys: pytest.CaptureFixture[str]
) -> None:
    ros1 = fmt == "bag"
    ts = store(ros1=ros1)
    msgs = messages(ts, 60)
    full = (write_bag if ros1 else write_mcap)(tmp_path / f"full.{fmt}", ts, msgs)
    cut = tmp_path / f"cut.{fmt}"
    data = full.read_bytes()
    cut.write_bytes(data[: int(len(data) * keep)])
    doc = _ingest(cut, tmp_path / "out")
    assert doc["complete"] is False and doc["warnings"]
    topics = doc["topics"]
    assert isinstance(topics, dict)
    total = sum(v["count"] for v in topics.values())
    assert 0 < total < len(msgs)
    # every kept message is exactly one of the log's, in order, for each topic
    for topic, v in topics.items():
        times = pq.read_table(tmp_path / "out" / "cut" / v["file"])["log_time_ns"].to_pylist()
        assert times == [m[2] for m in msgs if m[0] == topic][: len(times)]
    assert "warning:" in capsys.readouterr().err
    with pytest.raises(FormatError, match="--strict"):
        _ingest(cut, tmp_path / "strict", strict=True)
    assert not (tmp_path / "strict" / "cut").exists()


def test_crc_failure_skips_chunk(tmp_path: Path) -> None:
    ts = store()
    msgs = messages(ts, 60)
    log = write_mcap(tmp_path / "c.mcap", ts, msgs, compression="none", chunk_size=16 << 10)
    data = bytearray(log.read_bytes())
    pos = data.find(b"scanner_front_left", len(data) // 3)
    data[pos] ^= 0xFF  # flip a byte inside a chunk's records
    log.write_bytes(bytes(data))
    doc = _ingest(log, tmp_path / "out")
    assert doc["complete"] is False
    warnings = doc["warnings"]
    assert isinstance(warnings, list)
    assert any("CRC" in w for w in warnings)
    topics = doc["topics"]
    assert isinstance(topics, dict)
    assert 0 < sum(v["count"] for v in topics.values()) < len(msgs)


@pytest.mark.parametrize("content", [b"", b"hello, not a log at all\n" * 10, b"\x89MCAP0\r\n"])
def test_not_a_log_one_line_exit_1(
    tmp_path: Path, content: bytes, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        main(["ingest", str(bad), "--out", str(out)])
    assert exc.value.code == 1
    err = capsys.readouterr().err.strip()
    if content.startswith(b"\x89MCAP"):
        assert err.startswith("warning:") or err.startswith("error:")
    else:
        assert err.count("\n") == 0 and err.startswith("error:") and str(bad) in err
        assert not out.exists()


def test_missing_path(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="no such file"):
        ingest_inputs([tmp_path / "nope.bag"], tmp_path / "out", strict=False, msg_dirs=[], progress=False)


def test_bad_second_input_writes_nothing(tmp_path: Path) -> None:
    ts = store()
    good = write_mcap(tmp_path / "good.mcap", ts, messages(ts, 5))
    bad = tmp_path / "bad.bag"
    bad.write_bytes(b"#ROSBAG V2.0\ngarbage")
    with pytest.raises(FormatError):
        ingest_inputs([good, bad], tmp_path / "out", strict=False, msg_dirs=[], progress=False)
    assert not (tmp_path / "out" / "good").exists()


def test_duplicate_sessions(tmp_path: Path) -> None:
    ts = store()
    a = write_mcap(tmp_path / "x.mcap", ts, messages(ts, 3))
    (tmp_path / "d").mkdir()
    b = write_bag(tmp_path / "d" / "x.bag", store(ros1=True), messages(store(ros1=True), 3))
    with pytest.raises(UsageError, match="both"):
        ingest_inputs([a, b], tmp_path / "out", strict=False, msg_dirs=[], progress=False)


def test_sessions_manifest_keys(tmp_path: Path) -> None:
    ts = store()
    (tmp_path / "logs").mkdir()
    log = write_mcap(tmp_path / "logs" / "a.mcap", ts, messages(ts, 4))
    write_sessions(
        tmp_path / "sessions.yaml",
        [Session("train-A", log, "A", 1, "d1", "dem", "train", lap=2, extra={"sim": True})],
    )
    [r] = ingest_inputs(
        [tmp_path / "sessions.yaml"], tmp_path / "out", strict=False, msg_dirs=[], progress=False
    )
    doc = json.loads((r.out_dir / "ingest.json").read_text())
    assert r.session == "train-A"
    assert doc["keys"] == {
        "course": "A",
        "day": 1,
        "driver": "d1",
        "demonstrator": "dem",
        "role": "train",
        "track": None,
        "lap": 2,
        "sim": True,
    }
    meta = pq.read_schema(r.out_dir / "gaze.parquet").metadata
    assert meta[b"course"] == b"A" and meta[b"session"] == b"train-A"
    assert len(meta[b"source_sha256"]) == 64


@pytest.mark.parametrize("where", [0.5, 0.8])
def test_db3_damaged_page_keeps_messages_before_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, where: float, capsys: pytest.CaptureFixture[str]
) -> None:
    """A .db3 with a page of garbage: the messages fetched before it are kept, in order, and the log is incomplete."""
    from ladpipe.ingest import db3file

    monkeypatch.setattr(db3file, "FETCH", 16)
    ts = store()
    msgs = messages(ts, 200)
    folder = write_rosbag2(tmp_path / "bag", ts, msgs)
    [db3] = folder.glob("*.db3")
    data = bytearray(db3.read_bytes())
    page = data.find(b"scanner_front_left", int(len(data) * where)) // 4096
    data[page * 4096 : (page + 1) * 4096] = b"\xa5" * 4096
    log = tmp_path / "d.db3"
    log.write_bytes(bytes(data))
    doc = _ingest(log, tmp_path / "out")
    assert doc["complete"] is False
    warnings = doc["warnings"]
    assert isinstance(warnings, list) and any("damaged" in w and "\n" not in w for w in warnings)
    topics = doc["topics"]
    assert isinstance(topics, dict)
    assert 0 < sum(v["count"] for v in topics.values()) < len(msgs)
    for topic, v in topics.items():
        times = pq.read_table(tmp_path / "out" / "d" / v["file"])["log_time_ns"].to_pylist()
        assert times == [m[2] for m in msgs if m[0] == topic][: len(times)]
    assert "warning:" in capsys.readouterr().err


def test_db3_path_with_uri_characters(tmp_path: Path) -> None:
    """``?``, ``#`` and ``%`` in a folder name are not read as parts of the sqlite URI."""
    ts = store()
    msgs = messages(ts, 30)
    folder = write_rosbag2(tmp_path / "run", ts, msgs).rename(tmp_path / "run?1#a%20b")
    [db3] = folder.glob("*.db3")
    doc = _ingest(db3, tmp_path / "out")
    assert doc["complete"] is True
    topics = doc["topics"]
    assert isinstance(topics, dict)
    assert sum(v["count"] for v in topics.values()) == len(msgs)
