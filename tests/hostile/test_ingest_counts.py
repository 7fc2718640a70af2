"""ROS 2 storage whose rows ingest cannot place: every skipped message is counted, the ingest is marked
incomplete, and ``--strict`` refuses it with one line.

Issue 28: rows naming a topic id the ``topics`` table does not list were dropped silently (812 rows,
``complete: true``), and a topic carrying two types lost the second type's messages with ``complete: true``
(``--strict`` exited 0).
"""

from __future__ import annotations

import json
import re
import sqlite3
from collections import Counter
from pathlib import Path

import pytest

from ladpipe.cli import main
from tests.helpers.logs import messages, store, write_mcap, write_rosbag2


def _bag(tmp_path: Path) -> tuple[Path, Path]:
    ts = store()
    bag = write_rosbag2(tmp_path / "bag", ts, messages(ts, 40))
    return bag, next(bag.glob("*.db3"))


def _id(db: sqlite3.Connection, topic: str) -> int:
    return int(db.execute("SELECT id FROM topics WHERE name = ?", (topic,)).fetchone()[0])


def _ingest(argv: list[str], capsys: pytest.CaptureFixture[str], tally: Counter[str], code: int) -> str:
    tally["cases tried"] += 1
    with pytest.raises(SystemExit) as exc:
        main(["ingest", *argv, "--no-progress"])
    err = capsys.readouterr().err.strip()
    tally["tracebacks"] += "Traceback" in err
    assert (exc.value.code or 0) == code, err
    if code:
        assert err.startswith("error: ") and len(err.splitlines()) == 1, err
        tally["clean errors"] += 1
    return err


def _accounted(out: Path, db3: Path) -> dict[str, object]:
    """ingest.json, checked to account for every row of the storage: written, dropped, skipped or warned."""
    doc = json.loads((out / "bag" / "ingest.json").read_text())
    with sqlite3.connect(db3) as db:
        rows = int(db.execute("SELECT count(*) FROM messages").fetchone()[0])
    kept = sum(t["count"] + t["dropped"] + t["skipped"] for t in doc["topics"].values())
    warned = sum(int(m.group(1)) for w in doc["warnings"] if (m := re.search(r"(\d+) message\(s\) name", w)))
    assert kept + warned == rows, (kept, warned, rows, doc["warnings"])
    return doc


def test_rows_of_an_unlisted_topic_id_are_counted(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    bag, db3 = _bag(tmp_path)
    with sqlite3.connect(db3) as db:
        src = _id(db, "/user/cmd_vel")
        db.execute("INSERT INTO messages (topic_id, timestamp, data) "
                   "SELECT 99, timestamp + 1, data FROM messages WHERE topic_id = ?", (src,))
        stray = int(db.execute("SELECT count(*) FROM messages WHERE topic_id = 99").fetchone()[0])
    err = _ingest([str(bag), "--out", str(tmp_path / "out")], capsys, tally, 0)
    assert f"{stray} message(s) name topic id(s) 99 that the topics table does not list" in err
    doc = _accounted(tmp_path / "out", db3)
    assert doc["complete"] is False
    err = _ingest([str(bag), "--out", str(tmp_path / "strict"), "--strict"], capsys, tally, 1)
    assert "topic id(s) 99" in err and not (tmp_path / "strict" / "bag").exists()
    err = _ingest([str(bag), "--out", str(tmp_path / "some"), "--topics", "/gaze"], capsys, tally, 0)
    assert f"{stray} message(s) name topic id(s) 99" in err  # a selection still sees the rows it cannot place


def test_a_second_type_on_a_topic_is_counted(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    bag, db3 = _bag(tmp_path)
    with sqlite3.connect(db3) as db:
        cols = [r[1] for r in db.execute("PRAGMA table_info(topics)")]
        row = dict(zip(cols, db.execute("SELECT * FROM topics WHERE name = '/help_button'").fetchone(), strict=True))
        row.update({"id": 50, "name": "/user/cmd_vel"})
        db.execute(f"INSERT INTO topics ({', '.join(row)}) VALUES ({', '.join('?' * len(row))})", list(row.values()))
        db.execute("INSERT INTO messages (topic_id, timestamp, data) "
                   "SELECT 50, timestamp + 1, data FROM messages WHERE topic_id = ?", (_id(db, "/help_button"),))
        second = int(db.execute("SELECT count(*) FROM messages WHERE topic_id = 50").fetchone()[0])
    err = _ingest([str(bag), "--out", str(tmp_path / "out")], capsys, tally, 0)
    assert "topic /user/cmd_vel also carries std_msgs/msg/Bool" in err and "skipped" in err
    doc = _accounted(tmp_path / "out", db3)
    assert doc["complete"] is False and doc["topics"]["/user/cmd_vel"]["skipped"] == second
    err = _ingest([str(bag), "--out", str(tmp_path / "strict"), "--strict"], capsys, tally, 1)
    assert "also carries std_msgs/msg/Bool" in err and not (tmp_path / "strict" / "bag").exists()


@pytest.mark.parametrize("chunked", [True, False])
def test_mcap_messages_of_an_undescribed_channel_are_counted(
    chunked: bool, tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    """The MCAP side of the same hole: messages on a channel id no channel record describes."""
    from mcap.writer import Writer

    ts = store()
    typ = "std_msgs/msg/Bool"
    log = tmp_path / "stray.mcap"
    with log.open("wb") as f:
        w = Writer(f, use_chunking=chunked)
        w.start("ros2", "test")
        sid = w.register_schema(typ, "ros2msg", ts.generate_msgdef(typ, ros_version=2)[0].encode())
        cid = w.register_channel("/help_button", "cdr", sid)
        data = bytes(ts.serialize_cdr(ts.types[typ](data=True), typ))
        for i in range(10):
            w.add_message(cid, log_time=1_000 + i, data=data, publish_time=1_000 + i)
            w.add_message(cid + 7, log_time=1_000 + i, data=data, publish_time=1_000 + i)
        w.finish()  # type: ignore[no-untyped-call]
    err = _ingest([str(log), "--out", str(tmp_path / "out")], capsys, tally, 0)
    assert f"10 message(s) name channel id(s) {cid + 7} that no readable channel record describes" in err, err
    doc = json.loads((tmp_path / "out" / "stray" / "ingest.json").read_text())
    assert doc["complete"] is False and doc["topics"]["/help_button"]["count"] == 10
    err = _ingest([str(log), "--out", str(tmp_path / "strict"), "--strict"], capsys, tally, 1)
    assert "channel id(s)" in err


@pytest.mark.parametrize("chunked", [True, False])
def test_a_recorder_clock_stepping_back_is_recorded_per_topic(
    chunked: bool, tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    """Issue 28: ingest stores rows in log-time order, so a recorder clock stepped back 5 s left
    ``out_of_order_log: 0`` downstream; the order the recorder wrote in shows it, and ingest records it."""
    ts = store()
    step_at = 1_700_000_000_000_000_000 + 50 * 20_000_000
    msgs = [(a, b, t - 5_000_000_000 if t > step_at else t, c) for a, b, t, c in messages(ts, 100)]
    log = write_mcap(tmp_path / "step.mcap", ts, msgs, chunked=chunked)
    err = _ingest([str(log), "--out", str(tmp_path / "out")], capsys, tally, 0)
    assert "the recorder's log clock went back" in err and "/user/cmd_vel" in err, err
    doc = json.loads((tmp_path / "out" / "step" / "ingest.json").read_text())
    assert doc["complete"] is False
    [[before, after]] = doc["topics"]["/user/cmd_vel"]["log_clock_back"]
    assert before - after == 5_000_000_000 - 20_000_000 and before <= step_at < after + 5_000_000_000
    err = _ingest([str(log), "--out", str(tmp_path / "strict"), "--strict"], capsys, tally, 1)
    assert "log clock went back" in err
