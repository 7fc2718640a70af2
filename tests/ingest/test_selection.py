"""Ingesting some topics or a time range (``--protocol``, ``--topics``, ``--start``/``--end``) on every format,
chunks skipped by the readers' indexes, and byte arrays (camera frames) as binary."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from ladpipe.cli import main
from ladpipe.errors import UsageError
from ladpipe.ingest import ingest_inputs, topic_key
from ladpipe.ingest.api import parse_bound, selection
from ladpipe.ingest.formats import open_log
from ladpipe.ingest.model import Bound, Selection
from ladpipe.protocol import load_protocol
from tests.helpers.logs import (
    CAMERA,
    COMPRESSED,
    Message,
    camera_messages,
    store,
    write_bag,
    write_bag12,
    write_mcap,
    write_rosbag2,
)

SECONDS = 3.0
START = 1_700_000_000_000_000_000  # the first log time of camera_messages
FORMATS = ["mcap", "mcap-noindex", "bag", "bag-lz4", "bag12", "db3", "ros2-mcap"]


def _log(fmt: str, folder: Path) -> tuple[Path, list[Message]]:
    ts = store(ros1=fmt.startswith("bag"))
    msgs = camera_messages(ts, SECONDS)
    if fmt.startswith("mcap"):
        path = write_mcap(folder / "cam.mcap", ts, msgs, chunk_size=16 << 10, index=fmt == "mcap")
    elif fmt.startswith("bag12"):
        path = write_bag12(folder / "cam.bag", ts, msgs)
    elif fmt.startswith("bag"):
        path = write_bag(folder / "cam.bag", ts, msgs, compression="lz4" if fmt == "bag-lz4" else "none")
    else:
        path = write_rosbag2(folder / "cam", ts, msgs, storage="sqlite3" if fmt == "db3" else "mcap")
    return path, msgs


def _ingested(out: Path) -> dict[str, object]:
    doc: dict[str, object] = json.loads((out / "cam" / "ingest.json").read_text())
    return doc


@pytest.mark.parametrize("fmt", FORMATS)
def test_byte_arrays_ingest_as_binary_on_every_format(tmp_path: Path, fmt: str) -> None:
    log, msgs = _log(fmt, tmp_path)
    ingest_inputs([log], tmp_path / "out")
    for topic in (CAMERA, COMPRESSED):
        table = pq.read_table(tmp_path / "out" / "cam" / f"{topic_key(topic)}.parquet")
        assert table.schema.field("data").type == pa.binary()
        expected = [m[3].data.tobytes() for m in msgs if m[0] == topic]
        assert table.column("data").to_pylist() == expected
    assert pq.read_table(tmp_path / "out" / "cam" / f"{topic_key(CAMERA)}.parquet").column("width").to_pylist()[0] == 64


def test_a_camera_topic_stores_about_its_pixels(tmp_path: Path) -> None:
    """Incompressible pixels as binary cost at most 10 % over their bytes (a list of integers cost 2x)."""
    ts = store()
    msgs = camera_messages(ts, 4.0, width=160, height=120)
    log = write_mcap(tmp_path / "cam.mcap", ts, msgs, chunk_size=1 << 20)
    ingest_inputs([log], tmp_path / "out")
    pixels = sum(len(m[3].data) for m in msgs if m[0] == CAMERA)
    size = (tmp_path / "out" / "cam" / f"{topic_key(CAMERA)}.parquet").stat().st_size
    assert size <= 1.1 * pixels, (size, pixels)


@pytest.mark.parametrize("fmt", FORMATS)
def test_topics_and_a_time_range_ingest_exactly_what_they_select(tmp_path: Path, fmt: str) -> None:
    log, msgs = _log(fmt, tmp_path)
    wanted = frozenset({CAMERA, "/scan", "/not/recorded"})
    chosen = Selection(wanted, Bound(1_000_000_000, relative=True), Bound(2_000_000_000, relative=True), "--topics")
    ingest_inputs([log], tmp_path / "out", selection=chosen)
    doc = _ingested(tmp_path / "out")
    lo, hi = START + 1_000_000_000, START + 2_000_000_000
    expected: dict[str, list[int]] = {}
    for topic, _typ, t, _msg in msgs:
        if topic in wanted and lo <= t <= hi:
            expected.setdefault(topic, []).append(t)
    topics = doc["topics"]
    assert isinstance(topics, dict)
    assert set(topics) == {CAMERA, "/scan"}
    for topic, times in expected.items():
        table = pq.read_table(tmp_path / "out" / "cam" / str(topics[topic]["file"]))
        assert table.column("log_time_ns").to_pylist() == times
        assert topics[topic]["count"] == len(times)
    assert doc["complete"] is True
    assert doc["warnings"] == ["selected topic(s) /not/recorded are not in the log"]
    assert doc["selection"] == {
        "topics": sorted(wanted),
        "origin": "--topics",
        "start": {"given_s": 1.0, "from": "log start", "log_time_ns": lo},
        "end": {"given_s": 2.0, "from": "log start", "log_time_ns": hi},
        "log_start_ns": START,
    }


@pytest.mark.parametrize("fmt", ["mcap", "bag", "bag-lz4"])
def test_readers_skip_the_chunks_outside_a_selection(tmp_path: Path, fmt: str) -> None:
    """A time range and a topic found only early in the log read a fraction of the chunks; the messages that
    come out are exactly the selected ones."""
    log, msgs = _log(fmt, tmp_path)

    def read(chosen: Selection) -> tuple[int, int]:
        source = open_log(log)
        try:
            batches = list(source.batches(chosen))
            assert source.state.complete, source.state.warnings
            return sum(b.nbytes_read for b in batches), sum(len(b) for b in batches)
        finally:
            source.close()

    everything, n = read(Selection())
    assert n == len(msgs)
    window = Selection(start=Bound(START + 2_500_000_000), end=Bound(START + 2_600_000_000))
    part, n = read(window)
    assert n == sum(1 for m in msgs if START + 2_500_000_000 <= m[2] <= START + 2_600_000_000)
    assert part < everything / 3
    early = Selection(frozenset({"/tf"}), end=Bound(START + 200_000_000))
    part, n = read(early)
    assert n == sum(1 for m in msgs if m[0] == "/tf" and m[2] <= START + 200_000_000)
    assert part < everything / 3


def test_a_selection_on_a_log_without_indexes_scans_it(tmp_path: Path) -> None:
    """Without message indexes (or a summary) nothing can be skipped: every chunk is read, and the selection
    still comes out exact."""
    ts = store()
    msgs = camera_messages(ts, SECONDS)
    log = write_mcap(tmp_path / "cam.mcap", ts, msgs, chunk_size=16 << 10, index=False, summary=False)
    source = open_log(log)
    try:
        everything = sum(b.nbytes_read for b in source.batches())
    finally:
        source.close()
    source = open_log(log)
    try:
        batches = list(source.batches(Selection(frozenset({COMPRESSED}))))
    finally:
        source.close()
    assert sum(b.nbytes_read for b in batches) == everything
    assert sum(len(b) for b in batches) == sum(1 for m in msgs if m[0] == COMPRESSED)


def test_ingest_protocol_keeps_what_the_protocol_reads(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log, msgs = _log("mcap", tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(["ingest", str(log), "--out", str(tmp_path / "out"), "--no-progress", "--protocol",
              "generalisation-2019", "--start", "0.5"])
    assert exc.value.code in (0, None), capsys.readouterr().err
    doc = _ingested(tmp_path / "out")
    reads = set(load_protocol("generalisation-2019").read_topics())
    recorded = {m[0] for m in msgs}
    topics = doc["topics"]
    assert isinstance(topics, dict)
    assert set(topics) == reads & recorded
    assert CAMERA not in topics and "/scan" not in topics  # the protocol's scanners are /scan_front_left, ...
    chosen = doc["selection"]
    assert isinstance(chosen, dict)
    assert chosen["origin"] == "protocol generalisation-2019" and chosen["topics"] == sorted(reads)
    assert chosen["start"]["log_time_ns"] == START + 500_000_000 and chosen["end"] is None
    first = min(m[2] for m in msgs if m[0] == "/odom" and m[2] >= START + 500_000_000)
    assert topics["/odom"]["first_ns"] == first


def test_protocol_read_topics_are_its_roles_and_the_transforms() -> None:
    protocol = load_protocol("generalisation-2019")
    reads = protocol.read_topics()
    for value in protocol.topics.values():
        for topic in value if isinstance(value, list) else [value]:
            assert topic in reads
    assert "/tf_static" in reads and "/tf" in reads
    assert len(reads) == len(set(reads))


def test_start_and_end_are_from_the_log_start_or_absolute() -> None:
    assert parse_bound("12.5", option="--start") == Bound(12_500_000_000, relative=True)
    assert parse_bound("@1700000000.25", option="--start") == Bound(1_700_000_000_250_000_000)
    assert parse_bound("2023-11-14T22:13:20Z", option="--end") == Bound(1_700_000_000_000_000_000)
    for bad in ("soon", "2023-11-14T22:13:20", "@-5", "nan", "1e30"):
        with pytest.raises(UsageError):
            parse_bound(bad, option="--start")
    with pytest.raises(UsageError, match="both select topics"):
        selection(protocol="generalisation-2019", topics=["/scan"])
    with pytest.raises(UsageError, match="before --start"):
        selection(start="5", end="2")
    assert selection().everything
    assert selection(topics=["/a", "/b"]).topics == frozenset({"/a", "/b"})


def _read_all(log: Path, chosen: Selection | None = None) -> tuple[list[tuple[str, int, bytes]], bool]:
    """(topic, log time, raw bytes) of every message read, and whether the reader found the log complete."""
    source = open_log(log)
    try:
        out = []
        for b in source.batches(chosen):
            conns = source.connections
            for c, t, s, n in zip(b.conn.tolist(), b.time.tolist(), b.start.tolist(), b.length.tolist(), strict=True):
                out.append((conns[c].topic, t, b.buf[s : s + n].tobytes()))
        return sorted(out), source.state.complete
    finally:
        source.close()


@pytest.mark.parametrize(
    ("fmt", "cut"),
    [(f, False) for f in ("mcap", "bag", "bag-lz4", "db3", "bag12")]
    + [(f, True) for f in ("mcap", "bag", "bag-lz4", "bag12")],  # a cut sqlite file is no salvage case
)
def test_a_selection_reads_what_the_whole_log_holds_in_it(tmp_path: Path, fmt: str, cut: bool) -> None:
    """Selected or not, a reader yields the same messages of the selection, byte for byte; on a log cut off
    by a recorder that stopped (its indexes lost or partial) too."""
    log, _msgs = _log(fmt, tmp_path)
    if cut:
        data = log.read_bytes()
        log.write_bytes(data[: len(data) * 3 // 5])
    everything, complete = _read_all(log)
    assert complete is not cut
    cases = [
        Selection(frozenset({CAMERA})),
        Selection(frozenset({"/gaze", "/tf"}), Bound(START + 700_000_000), Bound(START + 1_900_000_000)),
        Selection(start=Bound(START + 1_500_000_000)),
        Selection(end=Bound(START + 300_000_000)),
        Selection(frozenset({"/nothing"})),
    ]
    for chosen in cases:
        got, _ = _read_all(log, chosen)
        lo = chosen.start.ns if chosen.start else -1
        hi = chosen.end.ns if chosen.end else 2**63
        assert got == [m for m in everything if chosen.wants(m[0]) and lo <= m[1] <= hi], chosen


def test_a_damaged_message_index_makes_its_chunk_read_not_skipped(tmp_path: Path) -> None:
    log, _msgs = _log("mcap", tmp_path)
    everything, _ = _read_all(log)
    data = bytearray(log.read_bytes())
    pos, damaged = 8, 0
    while pos + 9 <= len(data) and data[pos] != 0x0F:  # top-level records up to DataEnd
        op, ln = data[pos], int.from_bytes(data[pos + 1 : pos + 9], "little")
        if op == 0x07:  # a message index: its byte count no longer a multiple of 16
            count = int.from_bytes(data[pos + 11 : pos + 15], "little")
            data[pos + 11 : pos + 15] = (count + 1).to_bytes(4, "little")
            damaged += 1
        pos += 9 + ln
    assert damaged
    log.write_bytes(bytes(data))
    chosen = Selection(frozenset({CAMERA}), end=Bound(START + 1_000_000_000))
    got, _ = _read_all(log, chosen)
    assert got == [m for m in everything if m[0] == CAMERA and m[1] <= START + 1_000_000_000]
    source = open_log(log)
    try:
        assert sum(b.nbytes_read for b in source.batches(chosen)) == sum(b.nbytes_read for b in source.batches())
    finally:
        source.close()


def test_replay_reads_its_topics_through_the_selection(tmp_path: Path) -> None:
    """LogMessages (replay's door) asks the reader for its topics: the camera is never decoded or written."""
    from ladpipe.ingest.messages import LogMessages

    log, msgs = _log("mcap", tmp_path)
    with LogMessages(log, ["/gaze", "/tf"]) as read:
        assert read.counts() == {t: sum(1 for m in msgs if m[0] == t) for t in ("/gaze", "/tf")}
        assert sorted(p.name for p in read.folder.glob("*.parquet")) == ["gaze.parquet", "tf.parquet"]
        doc = json.loads((read.folder / "ingest.json").read_text())
        assert doc["selection"]["origin"] == "replay" and doc["warnings"] == []
        assert [m.topic for m in read][:2] == ["/gaze", "/tf"]
