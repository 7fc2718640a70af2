"""Replay's front door and ingest agree message for message on every log in ../shared/realdata.

Every log there (each ROS 2 bag folder, each file outside one, each folder of bare storage files) is ingested
with ``ingest_inputs`` and read with :class:`~ladpipe.ingest.messages.LogMessages` (what replay reads): both
refuse it with the same line, or both give the same messages, topic by topic and row by row, and the
messages come in log-time order.
"""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from ladpipe.errors import FormatError
from ladpipe.ingest import ingest_inputs, inspect_log
from ladpipe.ingest.messages import LogMessages
from ladpipe.ingest.storage import STORAGE_SUFFIXES
from tests.helpers.logs import same
from tests.helpers.paths import REALDATA

pytestmark = [
    pytest.mark.realdata,
    pytest.mark.skipif(not REALDATA.is_dir(), reason="../shared/realdata is not present"),
]
LOG_SUFFIXES = (".bag", ".zstd", *STORAGE_SUFFIXES)


def _logs() -> list[str]:
    """Every log under REALDATA, relative: bag folders (metadata.yaml, or storage files only) and loose files."""
    if not REALDATA.is_dir():
        return []
    folders = {p.parent for p in REALDATA.rglob("metadata.yaml")}
    out = {str(f.relative_to(REALDATA)) for f in folders}
    for p in REALDATA.rglob("*"):
        if not p.is_file() or not p.name.endswith(LOG_SUFFIXES) or any(f in p.parents for f in folders):
            continue
        out.add(str(p.relative_to(REALDATA)))
        if p.name.endswith(STORAGE_SUFFIXES) and "conformance" not in p.parts:
            out.add(str(p.parent.relative_to(REALDATA)))  # a folder of bare storage files is a log too
    return sorted(out)


def test_the_walk_finds_the_logs_sources_md_lists() -> None:
    logs = _logs()
    assert len(logs) > 150
    for rel in ("scan_tools/laser_scan_sparsifier/demo/demo.bag", "evo/test/data/tf_example",
                "rosbag2/rosbag2_py/test/resources/mcap/reindex_test_bags/multiple_files"):
        assert rel in logs


@pytest.mark.parametrize("rel", _logs())
def test_replay_reads_what_ingest_reads(rel: str, tmp_path: Path) -> None:
    path = REALDATA / rel
    try:
        [result] = ingest_inputs([path], tmp_path / "out", strict=False, msg_dirs=[], progress=False)
    except FormatError as err:
        with pytest.raises(FormatError) as again:
            topics = [t["name"] for t in inspect_log(path)["topics"]]
            with LogMessages(path, topics):
                pass
        assert again.value.line() == err.line()
        return
    doc = json.loads((result.out_dir / "ingest.json").read_text())
    with LogMessages(path, sorted(doc["topics"])) as log:
        messages = list(log)
        assert log.complete == result.complete and log.warnings == result.warnings
        assert log.types == {t: v["type"] for t, v in doc["topics"].items()}
    times = [m.log_time_ns for m in messages]
    assert times == sorted(times)
    for topic, info in doc["topics"].items():
        want = pq.read_table(result.out_dir / info["file"]).to_pylist()
        got = [m.row for m in messages if m.topic == topic]
        assert len(got) == info["count"]
        assert not list(same(got, want)), topic
    assert len(messages) == result.messages
