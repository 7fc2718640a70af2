"""One scanner rule for the lab and the chair: a scan with no real reading (a dead or blinded scanner: all NaN)
or of an impossible geometry (angle increment 0) is missing on both sides: sync leaves the tick's scan null (the
dataset drops the row) exactly where the chair, replaying the same log, falls back."""

from __future__ import annotations

import dataclasses
import shutil
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pytest
import yaml

from ladpipe.dataset import build_dataset
from ladpipe.errors import DataError
from ladpipe.ingest import ingest_inputs
from ladpipe.protocol import PIPELINES_DIR, load_protocol
from ladpipe.replay import observe_at, replay_log
from ladpipe.runtime.policy import AssistPolicy
from ladpipe.sim import simulate_experiment
from ladpipe.sync import sync_all

SESSION = "test-C-track2-help"
SCANNER = "/scan_back"


def _protocol(tmp: Path) -> Any:
    """The 2019 protocol with a fixed delay (the test course alone cannot estimate one)."""
    doc = yaml.safe_load((PIPELINES_DIR / "generalisation-2019.yaml").read_text())
    doc["alignment"] = {"delay_ms": 250}
    path = tmp / "fixed.yaml"
    path.write_text(yaml.safe_dump(doc))
    return load_protocol(path)


def _rewrite(log: Path, change: Any) -> None:
    """Rewrite ``log`` in place, ``change(k, n, msg)`` mapping the k-th of n /scan_back LaserScans (mcap's reader
    and writer, rosbags' CDR)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    with log.open("rb") as fh:
        records = [(s, c, m) for s, c, m in make_reader(fh).iter_messages(log_time_order=True)]
    n = sum(1 for _, c, _ in records if c.topic == SCANNER)
    out = log.with_suffix(".tmp")
    with out.open("wb") as fh:
        w = Writer(fh)
        w.start("ros2", "test")
        ids: dict[int, int] = {}
        k = 0
        for schema, channel, message in records:
            if channel.id not in ids:
                assert schema is not None
                sid = w.register_schema(schema.name, schema.encoding, schema.data)
                ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sid)
            data = message.data
            if channel.topic == SCANNER:
                msg = store.deserialize_cdr(data, "sensor_msgs/msg/LaserScan")
                data = bytes(store.serialize_cdr(change(k, n, msg), "sensor_msgs/msg/LaserScan"))
                k += 1
            w.add_message(ids[channel.id], message.log_time, data, message.publish_time)
        w.finish()  # type: ignore[no-untyped-call]
    out.replace(log)


def _blind(k: int, n: int, msg: Any) -> Any:
    """The middle third of the scans all NaN (the scanner blinded)."""
    if n // 3 <= k < 2 * n // 3:
        return dataclasses.replace(msg, ranges=np.full_like(msg.ranges, np.nan))
    return msg


def _flat(k: int, n: int, msg: Any) -> Any:
    return dataclasses.replace(msg, angle_increment=0.0)


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The session as the simulator writes it (its sessions.yaml), once for the module: each test changes
    its own copy."""
    raw = tmp_path_factory.mktemp("dead-scanner") / "raw"
    return simulate_experiment(raw, minutes=0.3, seed=1, plots=False, sessions=[SESSION])


def _lab_and_chair(simulated: Path, tmp: Path, change: Any) -> tuple[pl.DataFrame, dict[str, Any], Path]:
    manifest = Path(shutil.copytree(simulated.parent, tmp / "raw")) / simulated.name
    log = next((tmp / "raw").glob(f"{SESSION}.*"))
    _rewrite(log, change)
    ingest_inputs([manifest], tmp / "ingested", strict=True, msg_dirs=[], progress=False)
    sync_all(tmp / "ingested", tmp / "synced", _protocol(tmp))
    import json

    diag = json.loads((tmp / "synced" / f"{SESSION}.sync.json").read_text())
    return pl.read_parquet(tmp / "synced" / f"{SESSION}.parquet"), diag, log


def test_a_blinded_scanner_is_missing_in_sync_exactly_where_the_chair_falls_back(
    built_policy: Path, simulated: Path, tmp_path: Path, tally: Counter[str]
) -> None:
    synced, diag, log = _lab_and_chair(simulated, tmp_path, _blind)
    lab_missing = synced.get_column("scan").is_null().to_numpy()
    assert diag["unusable_scans"][SCANNER] > 10 and lab_missing.sum() >= diag["unusable_scans"][SCANNER]
    assert diag["coverage"]["scans"] == pytest.approx(1.0 - lab_missing.mean(), abs=1e-6)
    policy = AssistPolicy.load(built_policy, allow_unsigned=True)
    times = synced.get_column("features_t_ns").to_list()
    order = np.argsort(times, kind="stable")
    observed = observe_at(policy, log, [times[i] for i in order])
    chair_missing = np.zeros(len(times), dtype=bool)
    for i, obs in zip(order, observed, strict=True):
        chair_missing[i] = isinstance(policy._scan(obs), str)
    assert (chair_missing == lab_missing).all(), np.flatnonzero(chair_missing != lab_missing)[:10]
    summary = replay_log(built_policy, log, allow_unsigned=True)
    assert summary["fallbacks"].get("scan 2 has no valid beam", 0) > 10  # the blinded stretch, on the chair too
    tally["cases"] += 1


def test_an_impossible_geometry_is_missing_on_both_sides(
    built_policy: Path, simulated: Path, tmp_path: Path, tally: Counter[str]
) -> None:
    synced, diag, log = _lab_and_chair(simulated, tmp_path, _flat)
    assert synced.get_column("scan").is_null().all() and diag["coverage"]["scans"] == 0.0
    assert diag["unusable_scans"][SCANNER] == synced.height
    with pytest.raises(DataError, match="no tick has a usable scan"):
        build_dataset(tmp_path / "synced", tmp_path / "dataset", _protocol(tmp_path))
    summary = replay_log(built_policy, log, allow_unsigned=True)
    assert summary["assisted"] == 0
    assert set(summary["fallbacks"]) == {"scan 2 unusable: its angle increment is 0"}
    tally["cases"] += 1
    tally["clean errors"] += 1
