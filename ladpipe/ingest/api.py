"""The two entry points the CLI calls: :func:`inspect_log` (in :mod:`ladpipe.ingest.info`) and
:func:`ingest_inputs`.

Only light modules are imported here: :func:`ingest_inputs` starts hashing the inputs first and imports
the heavy ones (pyarrow, numpy, rosbags) while that runs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ladpipe.errors import UsageError
from ladpipe.ingest.digest import Hasher
from ladpipe.ingest.formats import open_log, session_name
from ladpipe.ingest.info import inspect_log
from ladpipe.ingest.storage import storage_files
from ladpipe.io import claim, owned_dir, safe_name

if TYPE_CHECKING:
    from ladpipe.ingest.model import Bound, Selection
    from ladpipe.ingest.session import IngestResult

__all__ = ["SESSION_KEYS", "ingest_inputs", "inspect_log", "parse_bound", "selection"]

SESSION_KEYS = ("course", "day", "driver", "demonstrator", "role", "track", "lap")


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
            name = safe_name(session_name(item), what="session (the log's name)", path=item)
            jobs.append(_Job(name, item, dict.fromkeys(SESSION_KEYS)))
    seen: dict[str, Path] = {}
    for job in jobs:
        if job.session in seen:
            raise UsageError(
                f"session {job.session!r} comes from both {seen[job.session]} and {job.log}",
                fix="give each log its own name or list them in a sessions.yaml with distinct ids",
            )
        seen[job.session] = job.log
    return jobs


def parse_bound(text: str, *, option: str) -> Bound:
    """A ``--start``/``--end`` value: seconds from the log's first message (``12.5``), or an absolute log
    time: ``@`` and seconds since the epoch (``@1700000000.25``) or an ISO 8601 time with its zone
    (``2024-05-01T12:00:00Z``)."""
    import datetime as dt
    from decimal import Decimal, InvalidOperation

    from ladpipe.ingest.model import Bound

    raw = text.strip()
    try:
        if raw.startswith("@") or not any(c in raw for c in "T:"):
            relative = not raw.startswith("@")
            seconds = Decimal(raw.removeprefix("@"))  # exact: a float would miss nanoseconds at epoch scale
            if not seconds.is_finite():
                raise ValueError("not a finite number")
            ns = int((seconds * 10**9).to_integral_value())
        else:
            when = dt.datetime.fromisoformat(raw.replace("Z", "+00:00"))
            if when.tzinfo is None:
                raise ValueError("no time zone")
            relative = False
            ns = (when - dt.datetime(1970, 1, 1, tzinfo=dt.UTC)) // dt.timedelta(microseconds=1) * 1000
    except (ValueError, InvalidOperation) as err:
        raise UsageError(
            f"{option} {text!r} is not a time ({err or 'not a number'})",
            fix=f"give {option} as seconds from the log's start (12.5), @<epoch seconds> or an ISO 8601 time "
            "with its zone (2024-05-01T12:00:00Z)",
        ) from err
    if abs(ns) >= 2**63 or (not relative and ns < 0):
        raise UsageError(f"{option} {text!r} is not a log time", fix="give a time between the epoch and 2262")
    return Bound(ns, relative)


def selection(
    *, protocol: str | None = None, topics: Sequence[str] | None = None, start: str | None = None,
    end: str | None = None,
) -> Selection:
    """What ``ladpipe ingest`` reads: the topics ``protocol`` reads (:meth:`ladpipe.protocol.Protocol.read_topics`)
    or ``topics`` (every topic without either), logged from ``start`` to ``end`` (:func:`parse_bound`)."""
    from ladpipe.ingest.model import Selection

    if protocol is not None and topics:
        raise UsageError("--protocol and --topics both select topics", fix="give one of them")
    wanted: frozenset[str] | None = None
    origin = ""
    if protocol is not None:
        from ladpipe.protocol import load_protocol

        loaded = load_protocol(protocol)
        wanted, origin = frozenset(loaded.read_topics()), f"protocol {loaded.name}"
    elif topics:
        wanted, origin = frozenset(topics), "--topics"
    lo = None if start is None else parse_bound(start, option="--start")
    hi = None if end is None else parse_bound(end, option="--end")
    if lo is not None and hi is not None and lo.relative == hi.relative and hi.ns < lo.ns:
        raise UsageError(f"--end {end} is before --start {start}", fix="give an --end after the --start")
    return Selection(wanted, lo, hi, origin)


def ingest_inputs(
    inputs: Sequence[str | Path],
    out: str | Path,
    *,
    strict: bool = False,
    msg_dirs: Sequence[str | Path] | None = None,
    progress: bool = False,
    replace: bool = False,
    selection: Selection | None = None,
) -> list[IngestResult]:
    """Ingest logs, ROS 2 bag folders and sessions.yaml manifests into ``out/<session>/``.

    Every input is opened (and so checked) before anything is written. ``strict``: refuse a cut-off or
    damaged log instead of keeping its complete messages; ``msg_dirs``: folders of custom ``.msg`` files; a
    session folder that a different log wrote is an error unless ``replace``; ``selection``: the topics and
    time range to ingest (:func:`selection`; everything by default)::

        from ladpipe.ingest import ingest_inputs
        results = ingest_inputs(["data/raw/sessions.yaml"], "data/ingested")
        print([(r.session, r.messages, r.complete) for r in results])
    """
    root, dirs = Path(out), [Path(p) for p in msg_dirs or []]
    if not inputs:
        raise UsageError("no input given", fix="pass a log, a ROS 2 bag folder or a sessions.yaml")
    given = [Path(p) for p in inputs]
    jobs = _jobs(given)
    claim_inputs = [*given, *(job.log for job in jobs)]
    claim(root, inputs=claim_inputs)  # refused before any log is read; marked once they all open
    hasher = Hasher([job.log for job in jobs], storage_files)
    sources = []
    try:
        from ladpipe.ingest.session import ingest_source  # heavy: imported while the hashing runs

        for job in jobs:
            sources.append(open_log(job.log))
        owned_dir(root, inputs=claim_inputs)
        results = []
        for i, (job, source) in enumerate(zip(jobs, sources, strict=True)):
            storage_files(job.log)  # a bad folder listing fails here, as before (not in the hasher)
            results.append(
                ingest_source(
                    source,
                    root / job.session,
                    session=job.session,
                    keys=job.keys,
                    digest=partial(hasher.digest, i),
                    msg_dirs=dirs,
                    strict=strict,
                    progress=progress,
                    replace=replace,
                    selection=selection,
                )
            )
        return results
    finally:
        hasher.close()
        for source in sources:
            source.close()
