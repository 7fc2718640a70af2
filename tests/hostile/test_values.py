"""Values of the wrong kind inside logs and protocols that parse: one line each, never a traceback.

A protocol mapping that uses a text field or a nested message as a number, a scan whose geometry is NaN, a
policy handed numbers it cannot hold: each is one error naming the file and the value (or, for the runtime,
a command that falls back), and nothing half-written.
"""

from __future__ import annotations

import dataclasses
import json
import sqlite3
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml

from ladpipe.cli import main
from ladpipe.protocol import PIPELINES_DIR
from ladpipe.replay import replay_log
from ladpipe.runtime import Command, Gaze, Observation, Scan
from tests.helpers.ingested import SessionSpec, key, write_session
from tests.helpers.logs import messages, store, write_mcap, write_rosbag2

T = 10_000_000_000


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str], tally: Counter[str]) -> str:
    tally["cases tried"] += 1
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err.strip()
    tally["tracebacks"] += "Traceback" in err
    assert exc.value.code == 1, err
    assert err.startswith("error: ") and len(err.splitlines()) == 1, err
    tally["clean errors"] += 1
    return err


@pytest.fixture(scope="module")
def ingested(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("values")
    write_session(root / "ing", SessionSpec(name="train-A", seconds=4.0))
    return root / "ing"


def _protocol(tmp_path: Path, **changes: Any) -> Path:
    doc = yaml.safe_load((PIPELINES_DIR / "generalisation-2019.yaml").read_text())
    doc["alignment"] = {"delay_ms": 0}
    for k, v in changes.items():
        doc["topics"][k] = v
    path = tmp_path / "lab.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


MAPPINGS = {
    "text field in arithmetic": ("header.frame_id * 0.5", "'header.frame_id' is a String field, not a number"),
    "text field bare": ("header.frame_id", "header.frame_id is not a number"),
    "nested message bare": ("twist", "twist is not a number"),
    "nested message in arithmetic": ("twist + 1", "'twist' is a Struct"),
    "text field in a function": ("abs(header.frame_id)", "'header.frame_id' is a String field"),
}


@pytest.mark.parametrize("case", list(MAPPINGS))
def test_a_field_that_is_not_a_number_is_one_line(
    case: str, ingested: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    expression, expected = MAPPINGS[case]
    protocol = _protocol(tmp_path, assist_cmd={"topic": "/assist/cmd_vel", "ang": expression})
    out = tmp_path / "synced"
    err = _cli(["sync", "--ingested", str(ingested), "--out", str(out), "--protocol", str(protocol)], capsys, tally)
    assert "assist__cmd_vel.parquet" in err and "assist_ang: " in err and expected in err, err
    assert "rerun `ladpipe ingest`" not in err  # the ingest is fine: the protocol's mapping is what to change
    assert not out.exists()


def _retype_scan(folder: Path, column: str, value: float) -> None:
    """Set one scanner's ``column`` to ``value`` in every row of its ingested table."""
    path = folder / f"{key('/scan_back')}.parquet"
    table = pq.read_table(path)
    i = table.schema.get_field_index(column)
    table = table.set_column(i, column, pa.array([value] * table.num_rows, pa.float32()))
    pq.write_table(table, path)


@pytest.mark.parametrize("column", ["angle_increment", "range_max", "angle_min", "range_min"])
def test_nan_scan_geometry_is_one_line(
    column: str, tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    folder = write_session(tmp_path / "ing", SessionSpec(name="train-A", seconds=4.0))
    _retype_scan(folder, column, float("nan"))
    out = tmp_path / "synced"
    err = _cli(["sync", "--ingested", str(tmp_path / "ing"), "--out", str(out)], capsys, tally)
    assert "scan_back.parquet" in err and column in err and "nan" in err.lower(), err
    assert not out.exists()


SCANS = ("/scan_front_left", "/scan_front_right", "/scan_back")


def _chair_messages(n: int, *, scan: Callable[[Any, int, Any], Any] | None = None) -> tuple[Any, list[Any]]:
    """The test mix with the artifact's topics: each ``/scan`` message on the three scanners' topics (or what
    ``scan(types, i, message)`` makes of it)."""
    ts = store()
    out = []
    for i, (topic, typ, t, msg) in enumerate(messages(ts, n)):
        if topic != "/scan":
            out.append((topic, typ, t, msg))
            continue
        for k, name in enumerate(SCANS):
            typ2, msg2 = (typ, msg) if scan is None else scan(ts.types, i, msg)
            out.append((name, typ2, t + k, msg2))
    return ts, out


def _replay(argv: list[str], capsys: pytest.CaptureFixture[str], tally: Counter[str]) -> str:
    return _cli(["replay", *argv, "--allow-unsigned"], capsys, tally)


def test_a_scan_topic_that_carries_twists_is_one_line(
    built_policy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    """Issue 28: ``KeyError: 'ranges'``."""
    def twist(types: Any, i: int, msg: Any) -> Any:
        v = types["geometry_msgs/msg/Vector3"](x=0.1, y=0.0, z=0.0)
        return "geometry_msgs/msg/Twist", types["geometry_msgs/msg/Twist"](linear=v, angular=v)

    ts, msgs = _chair_messages(20, scan=twist)
    log = write_mcap(tmp_path / "twist.mcap", ts, msgs)
    err = _replay([str(built_policy), str(log)], capsys, tally)
    assert err.startswith(f"error: {log}: scan topic /scan_front_left carries geometry_msgs/msg/Twist") and \
        "not a sensor_msgs/msg/LaserScan" in err, err


def test_a_million_beams_per_scan_is_refused_before_it_is_loaded(
    built_policy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    """Issue 28: scans of 1,000,000 beams (a 3.3 MB log) exhausted memory in replay."""
    import numpy as np

    def wide(types: Any, i: int, msg: Any) -> Any:
        header = dataclasses.replace(msg.header, frame_id="scanner")
        wide_msg = dataclasses.replace(msg, header=header, ranges=np.ones(1_000_000, np.float32))
        return "sensor_msgs/msg/LaserScan", wide_msg

    ts, msgs = _chair_messages(4, scan=wide)
    log = write_mcap(tmp_path / "wide.mcap", ts, msgs, chunk_size=1 << 20)
    assert log.stat().st_size < 4_000_000
    err = _replay([str(built_policy), str(log)], capsys, tally)
    assert "has about 1000000 beams per scan, more than the 16384" in err, err
    ingested = tmp_path / "ingested"
    main_ok = ["ingest", str(log), "--out", str(ingested), "--no-progress"]
    with pytest.raises(SystemExit) as exc:
        main(main_ok)
    assert exc.value.code in (0, None)
    capsys.readouterr()
    doc = yaml.safe_load((PIPELINES_DIR / "generalisation-2019.yaml").read_text())
    del doc["topics"]["joint_cmd"]  # the test mix has no /cmd_vel
    doc.pop("trials", None)  # its command is joint_cmd
    protocol = tmp_path / "lab.yaml"
    protocol.write_text(yaml.safe_dump(doc))
    err = _cli(["sync", "--ingested", str(ingested), "--out", str(tmp_path / "synced"), "--protocol", str(protocol)],
               capsys, tally)
    assert "beams, more than the 16384" in err, err


def test_a_db3_row_at_the_end_of_time_does_not_stretch_replay(
    built_policy: Path, tmp_path: Path, tally: Counter[str]
) -> None:
    """Issue 28: one db3 row at timestamp 2**63 - 1 made replay tick for minutes."""
    ts, msgs = _chair_messages(30)
    bag = write_rosbag2(tmp_path / "bag", ts, msgs)
    with sqlite3.connect(next(bag.glob("*.db3"))) as db:
        (cid,) = db.execute("SELECT id FROM topics WHERE name = '/user/cmd_vel'").fetchone()
        db.execute("UPDATE messages SET timestamp = ? WHERE id = (SELECT max(id) FROM messages WHERE topic_id = ?)",
                   (2**63 - 1, cid))
    tally["cases tried"] += 1
    started = time.perf_counter()
    result = replay_log(built_policy, bag, allow_unsigned=True)
    assert time.perf_counter() - started < 30
    assert result["log"]["silences_skipped"] == 1 and 0 < result["ticks"] < 10
    tally["clean errors"] += 1


def test_log_times_past_int64_are_counted_not_a_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    """Issue 28: an MCAP log time >= 2**63 raised ``OverflowError``; it is skipped, counted, and the ingest
    marked incomplete (``--strict`` refuses it)."""
    ts = store()
    msgs = messages(ts, 20)
    topic, typ, _, msg = msgs[-1]
    msgs[-1] = (topic, typ, 2**63 + 5, msg)
    for chunked in (True, False):  # through the chunks' message index, and by walking the records
        log = write_mcap(tmp_path / f"far-{chunked}.mcap", ts, msgs, chunked=chunked)
        out = tmp_path / f"out-{chunked}"
        tally["cases tried"] += 1
        with pytest.raises(SystemExit) as exc:
            main(["ingest", str(log), "--out", str(out), "--no-progress"])
        err = capsys.readouterr().err
        assert exc.value.code in (0, None) and "Traceback" not in err
        assert "1 message(s) have a log time of 2**63 ns or later" in err, err
        doc = json.loads(next(out.glob("*/ingest.json")).read_text())
        assert doc["complete"] is False and sum(t["count"] for t in doc["topics"].values()) == len(msgs) - 1
        tally["clean errors"] += 1
        err = _cli(["ingest", str(log), "--out", str(tmp_path / f"strict-{chunked}"), "--no-progress", "--strict"],
                   capsys, tally)
        assert "2**63" in err


@pytest.mark.parametrize("name", ["/" + "t" * 299, "/user\0cmd"])
def test_topic_names_that_cannot_name_a_file_are_counted(
    name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    """Issue 28: a 300-character topic (file name too long) or one with a NUL was a traceback."""
    ts = store()
    msgs = [(name if m[0] == "/user/cmd_vel" else m[0], *m[1:]) for m in messages(ts, 20)]
    log = write_mcap(tmp_path / "odd.mcap", ts, msgs)
    tally["cases tried"] += 1
    with pytest.raises(SystemExit) as exc:
        main(["ingest", str(log), "--out", str(tmp_path / "out"), "--no-progress"])
    err = capsys.readouterr().err
    assert exc.value.code in (0, None) and "Traceback" not in err and "cannot name a file" in err, err
    doc = json.loads((tmp_path / "out" / "odd" / "ingest.json").read_text())
    assert doc["unnamed_topics"] == {name: 20} and doc["complete"] is False
    assert sum(t["count"] for t in doc["topics"].values()) + 20 == len(msgs)
    tally["clean errors"] += 1


class _Unfloatable(float):
    def __float__(self) -> float:
        raise RuntimeError("no float for you")


@pytest.mark.parametrize(
    "user",
    [Command(10**400, 0.0, T), Command(0.1, _Unfloatable(0.2), T), Command(0.1, 0.2, stamp_ns=_Unfloatable(1.0))],
)
def test_predict_never_raises_on_numbers_it_cannot_hold(
    built_policy: Path, problem: dict[str, Any], user: Command, tally: Counter[str]
) -> None:
    """Issue 28: ``predict`` raised on ``Command(10**400, 0.0)`` and on objects whose ``__float__`` raises."""
    from ladpipe.runtime import AssistPolicy

    tally["cases tried"] += 1
    scans = [Scan(r[0], stamp_ns=T - 50_000_000) for r in problem["ranges"]]
    obs = Observation(scans=scans, gaze=Gaze(0.1, True, 0.9, T), user=user, t_ns=T)
    pred = AssistPolicy.load(built_policy, allow_unsigned=True).predict(obs)
    assert pred.fallback is not None and "stop" in pred.fallback and (pred.linear, pred.angular) == (0.0, 0.0)
    gaze = Observation(scans=scans, gaze=Gaze(_Unfloatable(0.1), True, _Unfloatable(0.9), T),
                       user=Command(0.1, 0.2, T), t_ns=T)
    pred = AssistPolicy.load(built_policy, allow_unsigned=True).predict(gaze)
    assert pred.fallback == "gaze not valid" and (pred.linear, pred.angular) == (0.1, 0.2)
    tally["clean errors"] += 1
