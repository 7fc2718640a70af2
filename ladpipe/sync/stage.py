"""The ``sync`` stage: every ingested session onto the grid, written together or not at all.

Where the protocol leaves the reaction delay to be estimated (``alignment: {delay_ms: auto}``), every session
is loaded first, each session's delay curve computed, and the curves pooled per demonstrator over the training
sessions only; each session is then sampled with its demonstrator's delay (a demonstrator with no training
session takes the pool of every training session). Cross-validation on a demonstrator's training sessions
decides whether that delay varies in time (:mod:`ladpipe.sync.varying`); where it does, every session of that
demonstrator, test sessions too, is sampled along its own estimated path: the delay is how the demonstrator
reacted in that session, not part of any model.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from ladpipe.io import atomic_dir, claim, write_json
from ladpipe.protocol import Protocol, load_protocol
from ladpipe.sessions import no_demonstrator
from ladpipe.sync.alignment import DelayCurve, DelayInputs, DelayPath, delay_curve, pool_curves
from ladpipe.sync.delay_inputs import delay_inputs
from ladpipe.sync.ingested import IngestedSession, find_sessions
from ladpipe.sync.schema import SYNCED_META_KEY, SYNCED_VERSION
from ladpipe.sync.session import LoadedSession, SyncResult, load_session, sample_session
from ladpipe.sync.varying import Smoothing, choose_smoothing, delay_path

__all__ = [
    "DIAGNOSTICS_SUFFIX",
    "TRAINING_DELAY_DIR",
    "candidate_delays",
    "estimate_delays",
    "sync_all",
    "sync_session",
    "write_synced",
]

#: ``<session>.sync.json`` beside ``<session>.parquet``: the session's sync diagnostics.
DIAGNOSTICS_SUFFIX = ".sync.json"
#: Subfolder holding each test session sampled along its own delay path once more, with the training courses'
#: steady delay: the test score under the estimate training gave, kept on record beside the main one.
TRAINING_DELAY_DIR = "training-delay"


def write_synced(result: SyncResult, folder: Path, session: str) -> Path:
    """Write one session's table (zstd, deterministic bytes) and its diagnostics into ``folder``."""
    meta = {
        "schema_version": SYNCED_VERSION,
        "session": session,
        "protocol": result.diagnostics["protocol"],
        "rate_hz": result.diagnostics["rate_hz"],
        "clock": result.diagnostics["clock"],
        "keys": result.diagnostics["keys"],
        "alignment": {"delay_ms": result.diagnostics["alignment"]["delay_ms"]},
    }
    table = result.table.replace_schema_metadata(
        {SYNCED_META_KEY: json.dumps(meta, sort_keys=True, default=str).encode()}
    )
    path = folder / f"{session}.parquet"
    pq.write_table(table, path, compression="zstd", row_group_size=65536)
    write_json(folder / f"{session}{DIAGNOSTICS_SUFFIX}", result.diagnostics)
    return path


def _is_training(loaded: LoadedSession) -> bool:
    return loaded.protocol.split.assign(loaded.sess.keys)[0] == "train"


def candidate_delays(protocol: Protocol) -> list[int]:
    """The delays (ns) the estimate scans: 0 to ``alignment.max_ms`` in ``alignment.step_ms`` steps."""
    a = protocol.alignment
    k = math.floor(a.max_ms / a.step_ms + 1e-9)
    return [round(i * a.step_ms * 1e6) for i in range(k + 1)]


def estimate_delays(
    loaded: list[LoadedSession], protocol: Protocol
) -> dict[str, tuple[int | DelayPath, dict[str, Any]]]:
    """Per session: the delay (ns, or a path in time) to sample it with and what the alignment record says."""
    if not protocol.alignment.auto:
        assert protocol.alignment.delay_ms is not None
        fixed = round(protocol.alignment.delay_ms * 1e6)
        return {ls.sess.name: (fixed, {"source": "fixed by the protocol"}) for ls in loaded}
    delays = candidate_delays(protocol)
    curves: dict[str, DelayCurve] = {}
    inputs: dict[str, DelayInputs] = {}
    for ls in loaded:
        own_inputs = None if no_demonstrator(ls.sess.keys) else delay_inputs(ls)
        curve = None if own_inputs is None else delay_curve(own_inputs, delays)
        if curve is not None and own_inputs is not None:
            curves[ls.sess.name], inputs[ls.sess.name] = curve, own_inputs
    training = {ls.sess.name for ls in loaded if _is_training(ls) and ls.sess.name in curves}
    who = {ls.sess.name: str(ls.sess.keys.get("demonstrator")) for ls in loaded}
    pools: dict[str, dict[str, Any]] = {}
    smoothing: dict[str, Smoothing] = {}
    for person in sorted({who[n] for n in training}):
        mine = [curves[n] for n in sorted(training) if who[n] == person]
        pooled = pool_curves(mine)
        assert pooled is not None
        chosen, why = choose_smoothing(mine, [inputs[n] for n in sorted(training) if who[n] == person])
        pools[person] = {
            **pooled.summary(),
            "sessions": sorted(n for n in training if who[n] == person),
            "varying": why,
        }
        if chosen is not None:
            smoothing[person] = chosen
    everyone = pool_curves([curves[n] for n in sorted(training)])
    fallback = everyone.summary() if everyone is not None else None
    out: dict[str, tuple[int | DelayPath, dict[str, Any]]] = {}
    for ls in loaded:
        name = ls.sess.name
        own = curves[name].summary() if name in curves else None
        pool = pools.get(who[name])
        if pool is not None:
            used, source = pool, f"estimated for demonstrator {who[name]!r} on the training sessions"
        elif fallback is not None:
            used, source = fallback, "estimated on every training session (this demonstrator has none)"
        elif own is not None:
            used, source = own, "this session's own estimate (no training session to pool)"
        else:
            used, source = {"delay_ms": 0.0}, "nothing to estimate from (no demonstrator stream): 0"
        record: dict[str, Any] = {"source": source, "demonstrator": who[name], "session": own}
        if pool is not None or fallback is not None:
            record["pooled"] = {k: used[k] for k in ("delay_ms", "ci_ms", "rows", "sessions", "varying") if k in used}
        sm = smoothing.get(who[name]) if pool is not None else None
        if sm is not None and name in curves:
            path, record["trajectory"] = delay_path(curves[name], sm, inputs[name])
            record["source"] = f"this session's own path in time (demonstrator {who[name]!r}'s delay varies)"
            out[name] = (path, record)
        else:
            out[name] = (round(float(used["delay_ms"]) * 1e6), record)
    return out


def sync_session(
    sess: IngestedSession, protocol: Protocol, *, delay_ns: int | None = None, allow_clock_faults: bool = False
) -> SyncResult:
    """One ingested session onto the protocol's grid, with ``delay_ns`` or else the delay
    :func:`estimate_delays` gives it on its own (the protocol's fixed delay, or this session's estimate)."""
    loaded = load_session(sess, protocol, allow_clock_faults=allow_clock_faults)
    if delay_ns is not None:
        return sample_session(loaded, delay_ns, {"source": "given"})
    delay, record = estimate_delays([loaded], protocol)[sess.name]
    return sample_session(loaded, delay, record)


def sync_all(
    ingested: str | Path, out: str | Path, protocol: Protocol | str | Path, *, allow_clock_faults: bool = False
) -> list[Path]:
    """Sync every session folder of ``ingested`` into ``out/<session>.parquet`` (+ ``.sync.json``).

    The whole folder is replaced at once: on any error the previous ``out`` stays as it was. A session with a
    clock fault is an error unless ``allow_clock_faults``: then what the fault spoils is dropped and counted.
    ``protocol``: a loaded :class:`Protocol`, a name in ``pipelines/`` or a protocol file::

        from ladpipe.sync import sync_all
        paths = sync_all("data/ingested", "data/synced", "generalisation-2019")
        print(len(paths), "sessions synced")
    """
    ingested, out = Path(ingested), Path(out)
    claim(out, inputs=[ingested])  # refused before any work (atomic_dir checks again at the swap)
    protocol = protocol if isinstance(protocol, Protocol) else load_protocol(protocol)
    loaded = [load_session(sess, protocol, allow_clock_faults=allow_clock_faults) for sess in find_sessions(ingested)]
    delays = estimate_delays(loaded, protocol)
    names: list[str] = []
    with atomic_dir(out, inputs=[ingested]) as tmp:
        for ls in loaded:
            delay, record = delays[ls.sess.name]
            write_synced(sample_session(ls, delay, record), tmp, ls.sess.name)
            names.append(ls.sess.name)
            if isinstance(delay, DelayPath) and not _is_training(ls):
                steady = round(float(record["pooled"]["delay_ms"]) * 1e6)
                again = {**record, "source": "the training courses' steady estimate (on record beside the path)"}
                again.pop("trajectory", None)
                (tmp / TRAINING_DELAY_DIR).mkdir(exist_ok=True)
                write_synced(sample_session(ls, steady, again), tmp / TRAINING_DELAY_DIR, ls.sess.name)
    return [out / f"{name}.parquet" for name in names]
