"""Ingest any ROS log (MCAP, ROS 1 bag, ROS 2 bag folder) into one Parquet file per (session, topic).

``inspect_log`` lists a log's topics; ``ingest_inputs`` writes ``OUT/<session>/<topic-key>.parquet`` and
``OUT/<session>/ingest.json``. Heavy message types decode in bulk with numpy; every other type goes through
rosbags' deserialisers. Importing this package is light (the readers and pyarrow load on first use; even
the entry points load on first use, so the console script can start hashing through
:mod:`ladpipe.ingest.digest` with nothing but the standard library loaded).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ladpipe.ingest.api import ingest_inputs, inspect_log
    from ladpipe.ingest.session import SCHEMA_VERSION, IngestResult
    from ladpipe.topics import topic_key

__all__ = ["SCHEMA_VERSION", "IngestResult", "ingest_inputs", "inspect_log", "topic_key"]


def __getattr__(name: str) -> Any:
    if name in ("ingest_inputs", "inspect_log"):
        from ladpipe.ingest import api

        return getattr(api, name)
    if name == "topic_key":
        from ladpipe.topics import topic_key

        return topic_key
    if name in ("SCHEMA_VERSION", "IngestResult"):
        from ladpipe.ingest import session

        return getattr(session, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
