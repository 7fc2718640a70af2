"""Ingest any ROS log (MCAP, ROS 1 bag, ROS 2 bag folder) into one Parquet file per (session, topic).

``inspect_log`` lists a log's topics; ``ingest_inputs`` writes ``OUT/<session>/<topic-key>.parquet`` and
``OUT/<session>/ingest.json``. Heavy message types decode in bulk with numpy; every other type goes through
rosbags' deserialisers.
"""

from ladpipe.ingest.api import ingest_inputs, inspect_log
from ladpipe.ingest.session import SCHEMA_VERSION, IngestResult, topic_key

__all__ = ["SCHEMA_VERSION", "IngestResult", "ingest_inputs", "inspect_log", "topic_key"]
