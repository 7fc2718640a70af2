"""Write logs with rosbags/mcap writers, ingest them, compare every value with rosbags' deserialisation."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq
import pytest
from rosbags.typesys.store import Typestore

from ladpipe.errors import FormatError
from ladpipe.ingest import db3file, ingest_inputs, inspect_log, parquet, topic_key
from tests.helpers.logs import Message, messages, same, store, to_py, write_bag, write_bag12, write_mcap, write_rosbag2

N = 45


def _reread(ts: Typestore, msg: Any, typ: str, *, ros1: bool) -> Any:
    """What rosbags deserialises from the bytes the writer stored."""
    if ros1:
        return ts.deserialize_ros1(ts.serialize_ros1(msg, typ), typ)
    return ts.deserialize_cdr(ts.serialize_cdr(msg, typ), typ)


def _check(out: Path, session: str, msgs: list[Message], ts: Typestore, *, ros1: bool = False) -> None:
    doc = json.loads((out / session / "ingest.json").read_text())
    assert doc["complete"] is True and doc["warnings"] == []
    by_topic: dict[str, list[Message]] = {}
    for m in msgs:
        by_topic.setdefault(m[0], []).append(m)
    assert set(doc["topics"]) == set(by_topic)
    for topic, expected in by_topic.items():
        info = doc["topics"][topic]
        assert info["count"] == len(expected)
        assert info["first_ns"] == expected[0][2] and info["last_ns"] == expected[-1][2]
        table = pq.read_table(out / session / f"{topic_key(topic)}.parquet")
        assert table.num_rows == len(expected)
        rows = table.to_pylist()
        for row, (_, _typ, t, msg) in zip(rows, expected, strict=True):
            assert row.pop("log_time_ns") == t
            stamp = row.pop("stamp_ns")
            ref: dict[str, Any] = to_py(_reread(ts, msg, _typ, ros1=ros1))
            if "header" in ref:
                assert stamp == ref["header"]["stamp"]["sec"] * 10**9 + ref["header"]["stamp"]["nanosec"]
            else:
                assert stamp is None
            diffs = list(same(row, ref))
            assert not diffs, f"{topic}: {diffs[:5]}"


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
@pytest.mark.parametrize("layout", ["chunked", "unchunked", "noindex", "nosummary"])
def test_mcap_roundtrip(tmp_path: Path, compression: str, layout: str) -> None:
    if layout == "unchunked" and compression != "none":
        pytest.skip("compression applies to chunks only")
    ts = store()
    msgs = messages(ts, N)
    log = write_mcap(
        tmp_path / "s.mcap",
        ts,
        msgs,
        compression=compression,
        chunked=layout != "unchunked",
        index=layout != "noindex",
        summary=layout != "nosummary",
    )
    ingest_inputs([log], tmp_path / "out", strict=True, msg_dirs=[], progress=False)
    _check(tmp_path / "out", "s", msgs, ts)


@pytest.mark.parametrize("compression", ["none", "bz2", "lz4"])
def test_bag_roundtrip(tmp_path: Path, compression: str) -> None:
    ts = store(ros1=True)
    msgs = messages(ts, N)
    log = write_bag(tmp_path / "s.bag", ts, msgs, compression=compression)
    ingest_inputs([log], tmp_path / "out", strict=True, msg_dirs=[], progress=False)
    _check(tmp_path / "out", "s", msgs, ts, ros1=True)


def test_bag12_roundtrip(tmp_path: Path) -> None:
    """ROS bag format 1.2 (#ROSRECORD V1.2): every value, as rosbags deserialises it."""
    ts = store(ros1=True)
    msgs = messages(ts, N)
    log = write_bag12(tmp_path / "s.bag", ts, msgs)
    assert inspect_log(log)["format"] == "bag-v1.2"
    ingest_inputs([log], tmp_path / "out", strict=True, msg_dirs=[], progress=False)
    _check(tmp_path / "out", "s", msgs, ts, ros1=True)


def test_bag12_cut_off_and_unindexed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A recorder that died: no index, and the last record cut; every complete message kept, warned."""
    from ladpipe.ingest import bag12

    monkeypatch.setattr(bag12, "SEGMENT", 4096)  # many segments
    ts = store(ros1=True)
    msgs = messages(ts, N)
    full = write_bag12(tmp_path / "full.bag", ts, msgs, index=False).read_bytes()
    log = tmp_path / "s.bag"
    log.write_bytes(full[:-7])
    with pytest.raises(FormatError, match="cut off inside a record"):
        ingest_inputs([log], tmp_path / "strict", strict=True, msg_dirs=[], progress=False)
    [result] = ingest_inputs([log], tmp_path / "out", strict=False, msg_dirs=[], progress=False)
    assert not result.complete
    assert result.messages == len(msgs) - 1
    doc = json.loads((tmp_path / "out" / "s" / "ingest.json").read_text())
    assert doc["complete"] is False and len(doc["warnings"]) == 1
    whole = tmp_path / "whole.bag"
    whole.write_bytes(full)
    [result] = ingest_inputs([whole], tmp_path / "out2", strict=False, msg_dirs=[], progress=False)
    assert result.messages == len(msgs) and not result.complete
    assert "no index" in result.warnings[0]
    topics = json.loads((tmp_path / "out2" / "whole" / "ingest.json").read_text())["topics"]
    assert set(topics) == {m[0] for m in msgs}
    for n in (16, 30):  # the magic alone; the file header cut short
        bad = tmp_path / f"bad{n}.bag"
        bad.write_bytes(full[:n])
        with pytest.raises(FormatError, match="without a file header record"):
            ingest_inputs([bad], tmp_path / "bad", strict=False, msg_dirs=[], progress=False)
        assert not (tmp_path / "bad").exists()


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_rosbag2_roundtrip(tmp_path: Path, storage: str) -> None:
    ts = store()
    msgs = messages(ts, N)
    log = write_rosbag2(tmp_path / "s", ts, msgs, storage=storage)
    ingest_inputs([log], tmp_path / "out", strict=True, msg_dirs=[], progress=False)
    _check(tmp_path / "out", "s", msgs, ts)


def test_inspect_counts(tmp_path: Path) -> None:
    ts = store()
    msgs = messages(ts, 12)
    info = inspect_log(write_mcap(tmp_path / "s.mcap", ts, msgs))
    assert info["format"] == "mcap"
    counts = {t["name"]: t["count"] for t in info["topics"]}
    assert counts == {topic: sum(1 for m in msgs if m[0] == topic) for topic in counts}
    assert {t["name"]: t["type"] for t in info["topics"]}["/gaze"] == "ladpipe_msgs/msg/GazeEstimate"


def test_deterministic_bytes(tmp_path: Path) -> None:
    ts = store()
    log = write_mcap(tmp_path / "s.mcap", ts, messages(ts, 20))
    for out in ("a", "b"):
        ingest_inputs([log], tmp_path / out, strict=False, msg_dirs=[], progress=False)
    for f in sorted((tmp_path / "a" / "s").iterdir()):
        assert f.read_bytes() == (tmp_path / "b" / "s" / f.name).read_bytes(), f.name


@pytest.mark.parametrize("fmt", ["mcap", "bag", "db3"])
@pytest.mark.parametrize("join", [0, 10**9])
def test_many_row_groups(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fmt: str, join: int) -> None:
    """Row groups of a few rows: later ones decode from the gathered batches with the cached layout."""
    monkeypatch.setattr(parquet, "ROW_GROUP_ROWS", 4)
    monkeypatch.setattr(parquet, "JOIN_BYTES", join)  # 0: no batch joined; 10**9: all joined
    monkeypatch.setattr(db3file, "FETCH", 16)
    ts = store(ros1=fmt == "bag")
    msgs = messages(ts, 120)
    if fmt == "mcap":
        log = write_mcap(tmp_path / "s.mcap", ts, msgs, chunk_size=8 << 10)
    elif fmt == "bag":
        log = write_bag(tmp_path / "s.bag", ts, msgs, compression="lz4")
    else:
        log = write_rosbag2(tmp_path / "s", ts, msgs, storage="sqlite3")
    ingest_inputs([log], tmp_path / "out", strict=True, msg_dirs=[], progress=False)
    _check(tmp_path / "out", "s", msgs, ts, ros1=fmt == "bag")
    assert pq.ParquetFile(tmp_path / "out" / "s" / "scan.parquet").metadata.num_row_groups > 4


def test_codecs_and_readers(tmp_path: Path) -> None:
    """Float arrays (LaserScan ranges) are ARRAY_COMPRESSION + BYTE_STREAM_SPLIT, the rest snappy; polars reads them."""
    import polars as pl

    from ladpipe.ingest.parquet import ARRAY_COMPRESSION

    ts = store()
    log = write_mcap(tmp_path / "s.mcap", ts, messages(ts, 20))
    ingest_inputs([log], tmp_path / "out", strict=True, msg_dirs=[], progress=False)
    path = tmp_path / "out" / "s" / "scan.parquet"
    group = pq.ParquetFile(path).metadata.row_group(0)
    columns = {group.column(i).path_in_schema: group.column(i) for i in range(group.num_columns)}
    expected = "UNCOMPRESSED" if ARRAY_COMPRESSION == "none" else ARRAY_COMPRESSION.upper()
    for leaf in ("ranges.list.element", "intensities.list.element"):
        column = columns.pop(leaf)
        assert column.compression == expected
        assert "BYTE_STREAM_SPLIT" in column.encodings
    assert {c.compression for c in columns.values()} == {"SNAPPY"}
    assert not any("BYTE_STREAM_SPLIT" in c.encodings for c in columns.values())
    frame = pl.read_parquet(path)
    assert frame["ranges"].to_list() == pq.read_table(path)["ranges"].to_pylist()
