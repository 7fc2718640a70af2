"""Real recordings no one here wrote (../shared/realdata, see its SOURCES.md): counts, conformance, errors."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from ladpipe.errors import FormatError
from ladpipe.ingest import ingest_inputs, inspect_log
from ladpipe.ingest.mcapfile import McapSource
from ladpipe.io import MARKER
from tests.helpers.paths import REALDATA

pytestmark = [
    pytest.mark.realdata,
    pytest.mark.skipif(not REALDATA.is_dir(), reason="../shared/realdata is not present"),
]

TURTLE = {
    "/rosout": 10,
    "/tf": 2688,
    "/tf_static": 1,
    "/turtle1/cmd_vel": 357,
    "/turtle1/color_sensor": 1351,
    "/turtle1/pose": 1344,
    "/turtle2/cmd_vel": 208,
    "/turtle2/color_sensor": 1344,
    "/turtle2/pose": 1344,
}
WBAG = {"AAA": 804, "BBB": 742, "CCC": 742, "DDD": 753, "EEE": 804, "FFF": 772, "GGG": 731, "HHH": 726}
TALKER = {"/parameter_events": 0, "/rosout": 10, "/topic": 10}
# Counts exactly as SOURCES.md lists them.
EXPECTED: dict[str, dict[str, int]] = {
    "datmo/examples/two_robots.bag": {
        "/encoder": 1132,
        "/imu/data": 3220,
        "/mocap_pose": 1896,
        "/rc_inputs": 1127,
        "/robot_1": 1896,
        "/robot_2": 1892,
        "/scan": 388,
        "/tf_static": 2,
        "/twist": 644,
        "/wheel_speeds": 1128,
    },
    "datmo/examples/intersection.bag": {
        "/ego_pose": 781,
        "/imu/data": 651,
        "/rc_inputs": 241,
        "/red_pose": 780,
        "/scan": 85,
        "/tf": 1560,
        "/wheel_speeds": 240,
    },
    "psen_scan_v2/test/hw_tests/template_success.bag": {
        "/laser_scanner/scan": 794,
        "/rosout": 13,
        "/rosout_agg": 4,
        "/tf_static": 1,
    },
    "robot_localization/test/test1.bag": {
        "/fix": 989,
        "/husky_velocity_controller/odom": 3952,
        "/imu/data": 11865,
    },
    "robot_localization/test/test2.bag": {"/imu/data": 3061, "/jackal_velocity_controller/odom": 3060},
    "evo/test/data/nav2_turtlebot.mcap": {"/amcl_pose": 135, "/odom": 2639, "/tf": 5422, "/tf_static": 1},
    "evo/test/data/tf_example.bag": {"/tf": 517, "/tf_static": 1},
    "evo/test/data/tf_example": {"/tf": 517, "/tf_static": 1},
    "scan_tools/laser_scan_matcher/demo/demo.bag": {"/scan": 360},
    "scan_tools/laser_scan_sparsifier/demo/demo.bag": {"scan": 123},  # #ROSRECORD V1.2 (rosbags refuses it)
    "rosbag.js/fixtures/example.bag": TURTLE,
    "rosbag.js/fixtures/example-bz2.bag": TURTLE,
    "rosbag.js/fixtures/example-lz4.bag": TURTLE,
    "rosbag.js/fixtures/example-unsorted-chunks.bag": {"foo": 3},
    "rosbag.js/fixtures/no-messages.bag": {},
    "rosbag2/rosbag2_py/test/resources/sqlite3/talker": TALKER,
    "rosbag2/rosbag2_py/test/resources/mcap/talker": TALKER,
    "rosbag2/rosbag2_py/test/resources/mcap/wbag": WBAG,
    "rosbag2/rosbag2_py/test/resources/sqlite3/wbag": WBAG,
    "rosbag2/rosbag2_tests/resources/mcap/cdr_test": {"/array_topic": 4, "/test_topic": 3},
    "rosbag2/rosbag2_tests/resources/mcap/bag_with_topics_and_service_events": {
        "/events/write_split": 0,
        "/test_service1/_service_event": 4,
        "/test_service2/_service_event": 4,
        "/test_topic1": 1,
        "/test_topic2": 1,
    },
    "rosbag2/rosbag2_cpp/test/rosbag2_cpp/bags/only_topics.mcap": {
        "/events/write_split": 0,
        "/parameter_events": 7,
        "/rosout": 0,
    },
    "rosbag2/rosbag2_cpp/test/rosbag2_cpp/bags/only_services.mcap": {"/add_two_ints/_service_event": 12},
    "rosbag2/rosbag2_transport/test/resources/mcap/test_bag_for_seek": {"topic1": 5},
    "rosbag2/rosbag2_py/test/resources/mcap/reindex_test_bags/multiple_files": {
        "/chatter": 1324 + 1324 + 529
    },
    "rosbag2/rosbag2_py/test/resources/sqlite3/reindex_test_bags/multiple_files": {
        "/chatter": 1324 + 1324 + 529
    },
    "rosbag2/rosbag2_tests/resources/reindex_test_bags/file_compression": {
        "/parameter_events": 0,
        "/rosout": 129 + 121 + 120 + 22,
        "/topic": 120 + 121 + 120 + 22,
    },
    "rosbag2/ros2bag/test/resources/empty_bag": {"/parameter_events": 0, "/rosout": 0},
    "mcap/testdata/db3/chatter.db3": {"/chatter": 7},
}


@pytest.mark.parametrize("rel", sorted(EXPECTED))
def test_counts_match_sources(rel: str, tmp_path: Path) -> None:
    path = REALDATA / rel
    info = inspect_log(path)
    assert {
        t["name"]: t["count"] for t in info["topics"] if t["count"] or t["name"] in EXPECTED[rel]
    } == EXPECTED[rel]
    [result] = ingest_inputs([path], tmp_path, strict=False, msg_dirs=[], progress=False)
    doc = json.loads((result.out_dir / "ingest.json").read_text())
    counts = {t: v["count"] for t, v in doc["topics"].items()}
    assert {t: c for t, c in counts.items() if c or t in EXPECTED[rel]} == EXPECTED[rel]
    for v in doc["topics"].values():
        table = pq.read_table(result.out_dir / v["file"])
        assert table.num_rows == v["count"]
        times = table["log_time_ns"].to_numpy()
        assert (times[1:] >= times[:-1]).all()


def _conformance() -> list[Path]:
    return sorted((REALDATA / "mcap" / "conformance").rglob("*.mcap")) if REALDATA.is_dir() else []


@pytest.mark.parametrize("path", _conformance(), ids=lambda p: p.stem)
def test_mcap_conformance(path: Path) -> None:
    expected = json.loads(path.with_suffix(".json").read_text())["records"]
    want = sorted(
        (int(f["channel_id"]), int(f["log_time"]), bytes(int(b) for b in f["data"]))
        for f in (dict(r["fields"]) for r in expected if r["type"] == "Message")
    )
    source = McapSource(path, all_channels=True)
    got = []
    for batch in source.batches():
        for c, t, s, n in zip(batch.conn, batch.time, batch.start, batch.length, strict=True):
            got.append((int(c), int(t), batch.buf[s : s + n].tobytes()))
    source.close()
    assert sorted(got) == want
    assert source.state.complete


@pytest.mark.parametrize(
    "rel, needle",
    [
        ("rosbag.js/fixtures/empty-file.bag", "file is empty"),
        ("rosbag2/rosbag2_tests/resources/mcap/wrong_rmw_test", "'wrong_format' is not supported"),
        ("rosbag2/rosbag2_tests/resources/sqlite3/wrong_rmw_test", "no definition for message type"),
        ("rosbag2/rosbag2_tests/resources/reindex_test_bags/target_metadata/file_compression", "missing"),
        ("rosbag2/rosbag2_tests/resources/test_msgs_string", "test_msgs/msg/Strings"),
        ("SOURCES.md", "not a ROS log"),
    ],
)
def test_broken_give_clean_errors(rel: str, needle: str, tmp_path: Path) -> None:
    with pytest.raises(FormatError, match=None) as info:
        ingest_inputs([REALDATA / rel], tmp_path / "out", strict=False, msg_dirs=[], progress=False)
    assert needle in info.value.line()
    assert "\n" not in info.value.line()
    left = [p.name for p in (tmp_path / "out").glob(".*")] + [p.name for p in (tmp_path / "out").glob("*")]
    assert sorted(n for n in left if n != MARKER and not n.endswith(".lock")) == []  # ladpipe's marker, locks only


def test_msg_dir_fixes_unknown_type(tmp_path: Path) -> None:
    msg = tmp_path / "msgs" / "test_msgs" / "msg"
    msg.mkdir(parents=True)
    (msg / "Strings.msg").write_text(
        "string string_value\nstring string_value_default1\nstring string_value_default2\n"
        "string string_value_default3\nstring string_value_default4\n"
        "string string_value_default5\nstring<=22 bounded_string_value\n"
        "string<=22 bounded_string_value_default1\nstring<=22 bounded_string_value_default2\n"
        "string<=22 bounded_string_value_default3\nstring<=22 bounded_string_value_default4\n"
        "string<=22 bounded_string_value_default5\n"
    )
    [r] = ingest_inputs(
        [REALDATA / "rosbag2/rosbag2_tests/resources/test_msgs_string"],
        tmp_path / "out",
        strict=False,
        msg_dirs=[tmp_path / "msgs"],
        progress=False,
    )
    assert r.messages == 10


def test_talker_qos_mismatch_and_old_log_definition(tmp_path: Path) -> None:
    """rosbags yields 0 of 20 from this folder (QoS mismatch); ladpipe ignores QoS. /rosout's bytes do not
    match the Humble Log definition, so it is kept raw with a warning, not dropped."""
    [r] = ingest_inputs(
        [REALDATA / "rosbag2/rosbag2_py/test/resources/sqlite3/talker"],
        tmp_path,
        strict=False,
        msg_dirs=[],
        progress=False,
    )
    assert r.messages == 20
    assert any("kept as raw bytes" in w for w in r.warnings)


def test_basic_types_without_msg_infix(tmp_path: Path) -> None:
    [r] = ingest_inputs(
        [REALDATA / "rosbag2/rosbag2_transport/test/resources/mcap/test_bag_for_seek"],
        tmp_path,
        strict=False,
        msg_dirs=[],
        progress=False,
    )
    doc = json.loads((r.out_dir / "ingest.json").read_text())
    assert doc["topics"]["topic1"]["type"] == "test_msgs/msg/BasicTypes"


def test_bag12_laser_scans_match_rosbags_deserialiser(tmp_path: Path) -> None:
    """The 2010 #ROSRECORD V1.2 LaserScan bag (rosbags refuses the file): every scan, value for value, as
    rosbags deserialises each message record with the definition embedded in the bag."""
    import struct

    import numpy as np
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    path = REALDATA / "scan_tools/laser_scan_sparsifier/demo/demo.bag"
    raw = path.read_bytes()
    pos, records = len(b"#ROSRECORD V1.2\n"), []
    while pos < len(raw):  # the records, walked here independently of ladpipe's reader
        (hl,) = struct.unpack_from("<I", raw, pos)
        fields, at = {}, pos + 4
        while at < pos + 4 + hl:
            (n,) = struct.unpack_from("<I", raw, at)
            key, _, value = raw[at + 4 : at + 4 + n].partition(b"=")
            fields[key], at = value, at + 4 + n
        (dl,) = struct.unpack_from("<I", raw, pos + 4 + hl)
        records.append((fields, raw[pos + 8 + hl : pos + 8 + hl + dl]))
        pos += 8 + hl + dl
    [definition] = [f[b"def"].decode() for f, _ in records if f[b"op"] == b"\x01"]
    ts = get_typestore(Stores.EMPTY)
    ts.register(get_types_from_msg(definition, "sensor_msgs/msg/LaserScan"))
    ts.register(get_types_from_msg("uint32 seq\ntime stamp\nstring frame_id", "std_msgs/msg/Header"))
    msgs = [(f, ts.deserialize_ros1(d, "sensor_msgs/msg/LaserScan")) for f, d in records if f[b"op"] == b"\x02"]
    assert len(msgs) == 123

    [r] = ingest_inputs([path], tmp_path, strict=True, msg_dirs=[], progress=False)
    assert r.complete and r.messages == 123
    table = pq.read_table(r.out_dir / "scan.parquet")
    assert table.schema.field("ranges").type.value_type == "float"
    for row, (fields, m) in zip(table.to_pylist(), msgs, strict=True):
        sec, nsec = struct.unpack("<II", fields[b"sec"] + fields[b"nsec"])
        assert row["log_time_ns"] == sec * 10**9 + nsec
        assert row["stamp_ns"] == m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
        assert row["header"]["seq"] == m.header.seq and row["header"]["frame_id"] == m.header.frame_id
        assert row["angle_increment"] == np.float32(m.angle_increment)
        assert np.array_equal(np.asarray(row["ranges"], dtype=np.float32), m.ranges)
        assert len(row["intensities"]) == len(m.intensities)
