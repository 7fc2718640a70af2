"""Simulate sessions with ladpipe's own simulator, ingest them, compare every value with rosbags."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from rosbags.highlevel import AnyReader

from ladpipe.ingest import ingest_inputs
from ladpipe.sessions import read_sessions
from ladpipe.sim import simulate_experiment
from tests.helpers.logs import same, to_py


@pytest.mark.parametrize("fmt", ["mcap", "bag", "db3"])
def test_sim_roundtrip(tmp_path: Path, fmt: str) -> None:
    manifest = simulate_experiment(tmp_path / "raw", minutes=0.1, seed=3, fmt=fmt, plots=False, sessions=["train-A"])
    results = ingest_inputs([manifest], tmp_path / "out", strict=True, msg_dirs=[], progress=False)
    session = {s.id: s for s in read_sessions(manifest)}
    assert results
    for r in results:
        doc = json.loads((r.out_dir / "ingest.json").read_text())
        assert doc["complete"] and doc["keys"]["course"] == session[r.session].course
        with AnyReader([session[r.session].log]) as reader:
            expected: dict[str, list[tuple[int, object]]] = {}
            for conn, t, raw in reader.messages():
                expected.setdefault(conn.topic, []).append((t, to_py(reader.deserialize(raw, conn.msgtype))))
        assert set(doc["topics"]) == set(expected)
        for topic, rows in expected.items():
            table = pq.read_table(r.out_dir / doc["topics"][topic]["file"]).to_pylist()
            assert len(table) == len(rows)
            for got, (t, ref) in zip(table, sorted(rows, key=lambda x: x[0]), strict=True):
                assert got.pop("log_time_ns") == t
                got.pop("stamp_ns")
                diffs = list(same(got, ref))
                assert not diffs, f"{topic}: {diffs[:3]}"
