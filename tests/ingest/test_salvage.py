"""The reproductions of issue 18: every complete message kept, or a clean error, never a silent loss."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

from ladpipe.errors import FormatError
from ladpipe.ingest import ingest_inputs, inspect_log
from ladpipe.ingest.formats import open_log
from tests.helpers.logs import messages, store, write_bag, write_mcap


def _ingest(log: Path, out: Path, *, strict: bool = False) -> dict[str, object]:
    [r] = ingest_inputs([log], out, strict=strict, msg_dirs=[], progress=False)
    return dict(json.loads((r.out_dir / "ingest.json").read_text()))


def _total(doc: dict[str, object]) -> int:
    topics = doc["topics"]
    assert isinstance(topics, dict)
    return sum(int(t["count"]) for t in topics.values())


def _after_last_chunk_index(data: bytes, fmt: str) -> list[int]:
    """Cut points inside the index records that follow the last chunk (one per index record)."""
    cuts = []
    if fmt == "mcap":
        pos, last = 8, False
        while pos + 9 <= len(data):
            op, ln = struct.unpack_from("<BQ", data, pos)
            if op == 0x06:
                last = True
            elif op == 0x07 and last:
                cuts.append(pos + 9 + ln // 2)
            elif op != 0x07:
                last = last and op == 0x06
            pos += 9 + ln
        return cuts[-7:]
    pos = 13
    while pos + 8 <= len(data):
        (hl,) = struct.unpack_from("<I", data, pos)
        (dl,) = struct.unpack_from("<I", data, pos + 4 + hl)
        if b"op=\x04" in data[pos + 4 : pos + 4 + hl]:
            cuts.append(pos + 8 + hl + 6)
        pos += 8 + hl + dl
    return cuts[-7:]


@pytest.mark.parametrize("fmt", ["mcap", "bag"])
def test_cut_inside_index_records_after_a_chunk_keeps_the_chunk(tmp_path: Path, fmt: str) -> None:
    """Issue 18: a log cut inside the index records after a chunk kept only the topics indexed so far."""
    ros1 = fmt == "bag"
    ts = store(ros1=ros1)
    msgs = messages(ts, 60)
    full = (write_bag if ros1 else write_mcap)(tmp_path / f"full.{fmt}", ts, msgs)
    data = full.read_bytes()
    cuts = _after_last_chunk_index(data, fmt)
    assert cuts
    for k, at in enumerate(cuts):
        cut = tmp_path / f"cut{k}.{fmt}"
        cut.write_bytes(data[:at])
        doc = _ingest(cut, tmp_path / "out")
        assert _total(doc) == len(msgs), f"cut at {at}"
        assert doc["complete"] is False


def test_flipped_bag_header_length_reads_every_chunk(realdata: Path, tmp_path: Path) -> None:
    """Issue 18: one flipped byte in example.bag's header length gave 0 of 8,647 with complete: true."""
    data = bytearray((realdata / "rosbag.js/fixtures/example.bag").read_bytes())
    data[14] ^= 0xFF
    bad = tmp_path / "flip.bag"
    bad.write_bytes(bytes(data))
    doc = _ingest(bad, tmp_path / "out", strict=True)
    assert _total(doc) == 8647
    warnings = doc["warnings"]
    assert isinstance(warnings, list) and any("damaged" in w for w in warnings)


def _corrupt_one_tf(src: Path, dest: Path) -> None:
    """example.bag with the first 4 bytes (the transforms count) of its sixth /tf message overwritten."""
    data = bytearray(src.read_bytes())
    source = open_log(src)
    try:
        tf = [c for c, v in source.connections.items() if v.topic == "/tf"]
        for batch in source.batches():
            rows = np.flatnonzero(np.isin(batch.conn, tf))
            if len(rows) > 5:
                i = int(rows[5])
                msg = bytes(batch.buf[batch.start[i] : batch.start[i] + batch.length[i]])
                break
    finally:
        source.close()
    at = data.find(msg)
    assert at > 0 and data.count(msg) == 1
    data[at : at + 4] = b"\xff\xff\xff\x7f"
    dest.write_bytes(bytes(data))


def test_one_corrupt_message_is_dropped_alone(realdata: Path, tmp_path: Path) -> None:
    """Issue 18: one corrupt /tf message turned all 2,688 into a raw column with complete: true."""
    bad = tmp_path / "badtf.bag"
    _corrupt_one_tf(realdata / "rosbag.js/fixtures/example.bag", bad)
    doc = _ingest(bad, tmp_path / "out")
    topics = doc["topics"]
    assert isinstance(topics, dict)
    assert topics["/tf"]["count"] == 2687 and topics["/tf"]["dropped"] == 1
    assert all(t["dropped"] == 0 for name, t in topics.items() if name != "/tf")
    assert _total(doc) == 8646 and doc["complete"] is False
    import pyarrow.parquet as pq

    table = pq.read_table(tmp_path / "out" / "badtf" / "tf.parquet")
    assert "raw" not in table.column_names and len(table) == 2687
    with pytest.raises(FormatError, match="do not decode"):
        _ingest(bad, tmp_path / "strict", strict=True)


@pytest.mark.parametrize("fmt", ["mcap", "bag"])
def test_log_that_shrinks_while_read_is_one_clean_error(tmp_path: Path, fmt: str) -> None:
    """Issue 18: a mapped log that shrank while read killed ingest with SIGBUS."""
    ros1 = fmt == "bag"
    ts = store(ros1=ros1)
    log = (write_bag if ros1 else write_mcap)(tmp_path / f"log.{fmt}", ts, messages(ts, 60))
    source = open_log(log)
    try:
        with log.open("r+b") as f:
            f.truncate(log.stat().st_size // 3)
        with pytest.raises(FormatError, match="shrank"):
            for _batch in source.batches():
                pass
    finally:
        source.close()


def test_inspect_agrees_with_ingest_on_a_cut_log(tmp_path: Path) -> None:
    ts = store()
    full = write_mcap(tmp_path / "full.mcap", ts, messages(ts, 60))
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    listed = sum(t["count"] for t in inspect_log(cut)["topics"])
    assert listed == _total(_ingest(cut, tmp_path / "out"))
