"""ladpipe.sync: scanners merged and inverted, every stream sampled causally onto the protocol's grid (the
demonstrator's reaction delay estimated and applied), diagnostics."""

from ladpipe.sync.grid import make_grid
from ladpipe.sync.ingested import IngestedSession, find_sessions
from ladpipe.sync.plan import compile_plan
from ladpipe.sync.schema import SYNCED_VERSION, synced_schema
from ladpipe.sync.session import SyncResult, load_session, sample_session
from ladpipe.sync.stage import DIAGNOSTICS_SUFFIX, estimate_delays, sync_all, sync_session

__all__ = [
    "DIAGNOSTICS_SUFFIX",
    "SYNCED_VERSION",
    "IngestedSession",
    "SyncResult",
    "compile_plan",
    "estimate_delays",
    "find_sessions",
    "load_session",
    "make_grid",
    "sample_session",
    "sync_all",
    "sync_session",
    "synced_schema",
]
