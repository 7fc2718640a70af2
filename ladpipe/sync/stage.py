"""The ``sync`` stage: every ingested session onto the grid, written together or not at all."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq

from ladpipe.io import atomic_dir, write_json
from ladpipe.protocol import Protocol, load_protocol
from ladpipe.sync.ingested import find_sessions
from ladpipe.sync.schema import SYNCED_META_KEY, SYNCED_VERSION
from ladpipe.sync.session import SyncResult, sync_session

__all__ = ["DIAGNOSTICS_SUFFIX", "sync_all", "write_synced"]

#: ``<session>.sync.json`` beside ``<session>.parquet``: the session's sync diagnostics.
DIAGNOSTICS_SUFFIX = ".sync.json"


def write_synced(result: SyncResult, folder: Path, session: str) -> Path:
    """Write one session's table (zstd, deterministic bytes) and its diagnostics into ``folder``."""
    meta = {
        "schema_version": SYNCED_VERSION,
        "session": session,
        "protocol": result.diagnostics["protocol"],
        "rate_hz": result.diagnostics["rate_hz"],
        "clock": result.diagnostics["clock"],
        "keys": result.diagnostics["keys"],
    }
    table = result.table.replace_schema_metadata(
        {SYNCED_META_KEY: json.dumps(meta, sort_keys=True, default=str).encode()}
    )
    path = folder / f"{session}.parquet"
    pq.write_table(table, path, compression="zstd", row_group_size=65536)
    write_json(folder / f"{session}{DIAGNOSTICS_SUFFIX}", result.diagnostics)
    return path


def sync_all(ingested: str | Path, out: str | Path, protocol: Protocol | str | Path) -> list[Path]:
    """Sync every session folder of ``ingested`` into ``out/<session>.parquet`` (+ ``.sync.json``).

    The whole folder is replaced at once: on any error the previous ``out`` stays as it was. ``protocol``: a
    loaded :class:`Protocol`, a name in ``pipelines/`` or a protocol file::

        from ladpipe.sync import sync_all
        paths = sync_all("data/ingested", "data/synced", "generalisation-2019")
        print(len(paths), "sessions synced")
    """
    ingested, out = Path(ingested), Path(out)
    protocol = protocol if isinstance(protocol, Protocol) else load_protocol(protocol)
    sessions = find_sessions(ingested)
    names: list[str] = []
    with atomic_dir(out) as tmp:
        for sess in sessions:
            write_synced(sync_session(sess, protocol), tmp, sess.name)
            names.append(sess.name)
    return [out / f"{name}.parquet" for name in names]
