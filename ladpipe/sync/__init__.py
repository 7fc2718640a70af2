"""ladpipe.sync: scanners merged and inverted, every stream resampled onto the protocol's grid,
diagnostics."""

from ladpipe.sync.ingested import IngestedSession, find_sessions
from ladpipe.sync.resample import live_window, make_grid, nearest, order_stream, previous
from ladpipe.sync.schema import SYNCED_VERSION, synced_schema
from ladpipe.sync.session import SyncResult, sync_session
from ladpipe.sync.stage import DIAGNOSTICS_SUFFIX, sync_all

__all__ = [
    "DIAGNOSTICS_SUFFIX",
    "SYNCED_VERSION",
    "IngestedSession",
    "SyncResult",
    "find_sessions",
    "live_window",
    "make_grid",
    "nearest",
    "order_stream",
    "previous",
    "sync_all",
    "sync_session",
    "synced_schema",
]
