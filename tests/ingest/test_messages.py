"""LogMessages (replay's front door): the rows ingest writes, merged in log-time order, for every format,
cut-off files included; topics not asked for are never decoded."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from ladpipe.errors import FormatError
from ladpipe.ingest import ingest_inputs
from ladpipe.ingest.messages import LogMessages
from tests.helpers.logs import messages, same, store, write_bag, write_bag12, write_mcap, write_rosbag2


def _write(fmt: str, tmp_path: Path, n: int = 60) -> tuple[Path, list[tuple[str, str, int, object]]]:
    ros1 = fmt in ("bag", "bag12")
    ts = store(ros1=ros1)
    msgs = messages(ts, n)
    if fmt == "mcap":
        return write_mcap(tmp_path / "log.mcap", ts, msgs), msgs
    if fmt == "bag":
        return write_bag(tmp_path / "log.bag", ts, msgs, compression="lz4"), msgs
    if fmt == "bag12":
        return write_bag12(tmp_path / "log.bag", ts, msgs), msgs
    return write_rosbag2(tmp_path / "log", ts, msgs), msgs


def _ingested(log: Path, out: Path) -> tuple[dict[str, list[dict[str, object]]], bool]:
    [r] = ingest_inputs([log], out, strict=False, msg_dirs=[], progress=False)
    doc = json.loads((r.out_dir / "ingest.json").read_text())
    rows = {t: pq.read_table(r.out_dir / v["file"]).to_pylist() for t, v in doc["topics"].items()}
    return rows, r.complete


@pytest.mark.parametrize("fmt", ["mcap", "bag", "bag12", "db3"])
def test_messages_are_the_ingested_rows_in_log_time_order(fmt: str, tmp_path: Path) -> None:
    log, msgs = _write(fmt, tmp_path)
    want, _ = _ingested(log, tmp_path / "out")
    topics = sorted({m[0] for m in msgs})
    with LogMessages(log, topics) as read:
        got = list(read)
        assert read.complete and read.counts() == {t: len(r) for t, r in want.items()}
    assert [m.log_time_ns for m in got] == sorted(m[2] for m in msgs)
    for topic in topics:
        assert not list(same([m.row for m in got if m.topic == topic], want[topic])), topic


@pytest.mark.parametrize("fmt", ["mcap", "bag"])
def test_a_cut_off_log_gives_what_ingest_salvages(fmt: str, tmp_path: Path) -> None:
    full, msgs = _write(fmt, tmp_path)
    cut = tmp_path / f"cut.{fmt}"
    cut.write_bytes(full.read_bytes()[: len(full.read_bytes()) * 2 // 3])
    want, complete = _ingested(cut, tmp_path / "out")
    assert not complete
    with LogMessages(cut, sorted(want)) as read:
        got = list(read)
        assert not read.complete and read.warnings
    assert 0 < len(got) < len(msgs)
    for topic, rows in want.items():
        assert not list(same([m.row for m in got if m.topic == topic], rows)), topic


def test_only_the_topics_asked_for_are_read(tmp_path: Path) -> None:
    log, msgs = _write("mcap", tmp_path)
    with LogMessages(log, ["/help_button", "/scan", "/nowhere"]) as read:
        got = list(read)
        assert set(read.types) == {"/help_button", "/scan"}
    assert {m.topic for m in got} == {"/help_button", "/scan"}
    assert len(got) == sum(m[0] in ("/help_button", "/scan") for m in msgs)


def test_a_log_ingest_refuses_is_refused_with_the_same_line(tmp_path: Path) -> None:
    bad = tmp_path / "notes.bag"
    bad.write_text("not a log\n")
    with pytest.raises(FormatError) as ingest_err:
        ingest_inputs([bad], tmp_path / "out", strict=False, msg_dirs=[], progress=False)
    with pytest.raises(FormatError) as read_err, LogMessages(bad, ["/scan"]):
        pass
    assert read_err.value.line() == ingest_err.value.line()
