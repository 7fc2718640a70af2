"""The two entry points the CLI calls: :func:`inspect_log` and :func:`ingest_inputs`.

Only light modules are imported here: :func:`ingest_inputs` starts hashing the inputs first and imports
the heavy ones (pyarrow, numpy, rosbags) while that runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ladpipe.errors import UsageError
from ladpipe.ingest.digest import Hasher
from ladpipe.ingest.formats import open_log, session_name, storage_files

if TYPE_CHECKING:
    from ladpipe.ingest.session import IngestResult

__all__ = ["SESSION_KEYS", "ingest_inputs", "inspect_log"]

SESSION_KEYS = ("course", "day", "driver", "demonstrator", "role", "track", "lap")


def inspect_log(path: Path) -> dict[str, Any]:
    """Topics, types, counts and first/last log times of a log, without decoding any message."""
    import numpy as np

    from ladpipe.ingest.types import normalize_type

    source = open_log(path)
    counts: dict[int, int] = {}
    first: dict[int, int] = {}
    last: dict[int, int] = {}
    try:
        for batch in source.batches():
            if not len(batch):
                continue
            ids, inverse = np.unique(batch.conn, return_inverse=True)
            n = np.bincount(inverse)
            lo = np.full(len(ids), np.iinfo(np.int64).max)
            hi = np.full(len(ids), np.iinfo(np.int64).min)
            np.minimum.at(lo, inverse, batch.time)
            np.maximum.at(hi, inverse, batch.time)
            for cid, c, a, b in zip(ids.tolist(), n.tolist(), lo.tolist(), hi.tolist(), strict=True):
                counts[cid] = counts.get(cid, 0) + c
                first[cid] = min(first.get(cid, a), a)
                last[cid] = max(last.get(cid, b), b)
        topics: dict[str, dict[str, Any]] = {}
        for cid, conn in sorted(source.connections.items()):
            t = topics.setdefault(
                conn.topic,
                {
                    "name": conn.topic,
                    "type": normalize_type(conn.msgtype) if conn.msgtype else "",
                    "count": 0,
                    "first_ns": None,
                    "last_ns": None,
                },
            )
            if counts.get(cid):
                t["count"] += counts[cid]
                t["first_ns"] = first[cid] if t["first_ns"] is None else min(t["first_ns"], first[cid])
                t["last_ns"] = last[cid] if t["last_ns"] is None else max(t["last_ns"], last[cid])
        return {
            "path": str(path),
            "format": source.format,
            "complete": source.state.complete,
            "warnings": list(source.state.warnings),
            "topics": [topics[k] for k in sorted(topics)],
        }
    finally:
        source.close()


@dataclass(frozen=True)
class _Job:
    session: str
    log: Path
    keys: dict[str, Any]


def _jobs(inputs: list[Path]) -> list[_Job]:
    jobs: list[_Job] = []
    for item in inputs:
        if item.is_file() and item.suffix in (".yaml", ".yml"):
            from ladpipe.sessions import read_sessions  # yaml: only for manifests

            for s in read_sessions(item):
                keys = {k: getattr(s, k) for k in SESSION_KEYS}
                keys.update(s.extra)
                jobs.append(_Job(s.id, s.log, keys))
        else:
            jobs.append(_Job(session_name(item), item, dict.fromkeys(SESSION_KEYS)))
    seen: dict[str, Path] = {}
    for job in jobs:
        if job.session in seen:
            raise UsageError(
                f"session {job.session!r} comes from both {seen[job.session]} and {job.log}",
                fix="give each log its own name or list them in a sessions.yaml with distinct ids",
            )
        seen[job.session] = job.log
    return jobs


def ingest_inputs(
    inputs: list[Path],
    out: Path,
    *,
    strict: bool,
    msg_dirs: list[Path],
    progress: bool,
    replace: bool = False,
) -> list[IngestResult]:
    """Ingest logs, ROS 2 bag folders and sessions.yaml manifests into ``out/<session>/``.

    Every input is opened (and so checked) before anything is written. A session folder that a different
    log wrote is an error unless ``replace``.
    """
    if not inputs:
        raise UsageError("no input given", fix="pass a log, a ROS 2 bag folder or a sessions.yaml")
    jobs = _jobs(inputs)
    hasher = Hasher([job.log for job in jobs], storage_files)
    sources = []
    try:
        from ladpipe.ingest.session import ingest_source  # heavy: imported while the hashing runs

        for job in jobs:
            sources.append(open_log(job.log))
        results = []
        for i, (job, source) in enumerate(zip(jobs, sources, strict=True)):
            storage_files(job.log)  # a bad folder listing fails here, as before (not in the hasher)
            results.append(
                ingest_source(
                    source,
                    out / job.session,
                    session=job.session,
                    keys=job.keys,
                    digest=partial(hasher.digest, i),
                    msg_dirs=msg_dirs,
                    strict=strict,
                    progress=progress,
                    replace=replace,
                )
            )
        return results
    finally:
        hasher.close()
        for source in sources:
            source.close()
