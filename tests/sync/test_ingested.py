"""Sync finds ingest's files by the one topic-key rule (ladpipe.topics.topic_key)."""

from __future__ import annotations

from pathlib import Path

from ladpipe.ingest import topic_key
from ladpipe.sync.ingested import IngestedSession


def test_topic_key_is_the_design_rule() -> None:
    assert topic_key("/user/cmd_vel") == "user__cmd_vel"
    assert topic_key("scan") == "scan"
    assert topic_key("/") == "_root"


def test_sync_looks_for_the_file_ingest_names(tmp_path: Path) -> None:
    for topic in ("/", "/a/b"):
        (tmp_path / f"{topic_key(topic)}.parquet").write_bytes(b"")
    sess = IngestedSession(name="s", folder=tmp_path, keys={}, topics={}, doc={})
    assert sess.has_file("/") and sess.has_file("/a/b") and not sess.has_file("/c")
