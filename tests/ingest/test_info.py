"""``ladpipe inspect`` tells what ``rosbag info`` tells: span, size, compression, per-topic count, type, rate."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ladpipe.cli import main
from ladpipe.ingest import inspect_log
from tests.helpers.logs import messages, store, write_bag, write_mcap, write_rosbag2
from tests.helpers.paths import REALDATA


def _log(fmt: str, tmp_path: Path, compression: str) -> tuple[Path, list[tuple[str, str, int, object]]]:
    ts = store(ros1=fmt == "bag")
    msgs = messages(ts, 80)
    odom = [m for m in msgs if m[0] == "/odom"]
    help_ = [m for m in msgs if m[0] == "/help_button"]
    msgs = [m for m in msgs if m[0] not in ("/odom", "/help_button")] + odom[:2] + help_[:1]
    msgs.sort(key=lambda m: m[2])
    if fmt == "mcap":
        return write_mcap(tmp_path / "s.mcap", ts, msgs, compression=compression), msgs
    if fmt == "bag":
        return write_bag(tmp_path / "s.bag", ts, msgs, compression=compression), msgs
    return write_rosbag2(tmp_path / "s", ts, msgs), msgs


@pytest.mark.parametrize(("fmt", "compression"), [("mcap", "zstd"), ("mcap", "none"), ("bag", "lz4"),
                                                  ("bag", "none"), ("db3", "none")])
def test_span_size_compression_counts_and_rates(fmt: str, compression: str, tmp_path: Path) -> None:
    log, msgs = _log(fmt, tmp_path, compression)
    info = inspect_log(log)
    times = [m[2] for m in msgs]
    assert (info["start_ns"], info["end_ns"]) == (min(times), max(times))
    assert info["duration_s"] == pytest.approx((max(times) - min(times)) / 1e9)
    assert info["messages"] == len(msgs) and info["complete"]
    files = [log] if log.is_file() else [p for p in log.iterdir() if p.suffix == ".db3"]
    assert info["size_bytes"] == sum(p.stat().st_size for p in files)
    chunks = info["compression"]["chunks"]
    assert list(chunks) == ([] if fmt == "db3" else [compression]) and info["compression"]["file"] is None
    for t in info["topics"]:
        mine = [m[2] for m in msgs if m[0] == t["name"]]
        assert t["count"] == len(mine) and (t["first_ns"], t["last_ns"]) == (mine[0], mine[-1])
        if len(mine) <= 2:
            assert t["rate_hz"] is None
        else:
            assert t["rate_hz"] == pytest.approx((len(mine) - 1) * 1e9 / (mine[-1] - mine[0]))
    assert {t["name"]: t["count"] for t in info["topics"]}["/odom"] == 2


def test_cli_text_reads_like_rosbag_info_and_json_keeps_the_design_shape(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log, _ = _log("bag", tmp_path, "lz4")
    with pytest.raises(SystemExit) as done:
        main(["inspect", str(log)])
    assert done.value.code in (0, None)
    text = capsys.readouterr().out
    for head in ("path:", "duration:", "start:", "end:", "size:", "messages:", "compression: lz4 [", "topics:"):
        assert head in text
    lines = {line.removeprefix("topics:").split()[0]: line for line in text.splitlines() if " msgs" in line}
    assert "@" not in lines["/help_button"] and "@" not in lines["/odom"] and " Hz : " in lines["/scan"]
    with pytest.raises(SystemExit):
        main(["inspect", str(log), "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert {"path", "format", "topics"} <= set(doc)
    assert all({"name", "type", "count", "first_ns", "last_ns", "rate_hz"} <= set(t) for t in doc["topics"])


@pytest.mark.realdata
@pytest.mark.skipif(not REALDATA.is_dir(), reason="../shared/realdata is not present")
@pytest.mark.parametrize(("rel", "chunks", "file"), [
    ("rosbag.js/fixtures/example-bz2.bag", {"bz2": 1}, None),
    ("rosbag.js/fixtures/example-lz4.bag", {"lz4": 1}, None),
    ("evo/test/data/nav2_turtlebot.mcap", {"zstd": 1}, None),
    ("rosbag2/rosbag2_tests/resources/reindex_test_bags/file_compression", {}, "zstd"),
])
def test_real_logs_compression(rel: str, chunks: dict[str, int], file: str | None) -> None:
    info = inspect_log(REALDATA / rel)
    assert info["compression"] == {"chunks": chunks, "file": file}
