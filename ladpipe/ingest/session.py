"""One log -> one session folder: ``<topic-key>.parquet`` per topic, then ``ingest.json`` (written last).

The folder is built beside its destination and swapped in only when complete, so a failed or strict-mode
ingest leaves any earlier good folder as it was.
"""

from __future__ import annotations

import gc
import json
import sys
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ladpipe import __version__
from ladpipe.errors import FormatError
from ladpipe.ingest.decode import TopicDecoder
from ladpipe.ingest.model import Batch, Connection, LogSource, Selection
from ladpipe.ingest.parquet import TopicWriter, WriteQueue
from ladpipe.ingest.progress import progress_bar
from ladpipe.ingest.types import TypeRegistry, normalize_type
from ladpipe.io import atomic_dir, exclusive, read_json, write_json
from ladpipe.topics import topic_key, topic_problem

__all__ = ["SCHEMA_VERSION", "IngestResult", "ingest_source"]

SCHEMA_VERSION = 1
GC_BYTES = 64 << 20


@dataclass(frozen=True)
class IngestResult:
    """What one session's ingest wrote."""

    session: str
    messages: int
    topics: int
    out_dir: Path
    complete: bool = True
    warnings: list[str] = field(default_factory=list)


class _Session:
    """The per-topic writers of one session being ingested."""

    def __init__(
        self,
        source: LogSource,
        tmp: Path,
        *,
        msg_dirs: list[Path],
        base_meta: dict[str, str],
        queue: WriteQueue,
        selection: Selection,
    ) -> None:
        self.source, self.tmp, self.base_meta, self.queue = source, tmp, base_meta, queue
        self.selection = selection
        self.registries = {enc: TypeRegistry(msg_dirs, ros1=enc == "ros1") for enc in ("cdr", "ros1")}
        self.writers: dict[str, TopicWriter] = {}
        self.by_conn: dict[int, TopicWriter | None] = {}
        self.types: dict[str, str] = {}
        self.keys: dict[str, str] = {}
        #: Connections skipped for carrying a second type on a topic, or a name that cannot name a file:
        #: messages skipped.
        self.other_type: dict[int, int] = {}
        self.unnamed: dict[int, int] = {}

    def unnamed_topics(self) -> dict[str, int]:
        """Messages skipped per topic whose name cannot name a file."""
        out: dict[str, int] = {}
        for cid, n in self.unnamed.items():
            topic = self.source.connections[cid].topic
            out[topic] = out.get(topic, 0) + n
        return out

    def clock_steps(self) -> dict[str, list[tuple[int, int]]]:
        """Per topic written, ``(log time before, log time after)`` wherever the log clock went back."""
        out: dict[str, list[tuple[int, int]]] = {}
        for cid, before, after in self.source.state.clock_steps:
            conn = self.source.connections.get(cid)
            if conn is not None and conn.topic in self.writers:
                out.setdefault(conn.topic, []).append((before, after))
        return out

    def skipped(self, topic: str) -> int:
        """Messages on ``topic`` skipped for being of another type than its first."""
        conns = self.source.connections
        return sum(n for cid, n in self.other_type.items() if conns[cid].topic == topic)

    def writer(self, cid: int) -> TopicWriter | None:
        if cid in self.by_conn:
            return self.by_conn[cid]
        conn = self.source.connections[cid]
        if (problem := topic_problem(conn.topic)) is not None:
            self.source.state.warn(f"{problem}, so it cannot name a file; its messages are skipped (counted in "
                                   "ingest.json: unnamed_topics)")
            self.unnamed[cid] = 0
            self.by_conn[cid] = None
            return None
        typename = normalize_type(conn.msgtype) if conn.msgtype else ""
        existing = self.writers.get(conn.topic)
        if existing is not None:
            if self.types[conn.topic] != typename:
                self.source.state.warn(
                    f"topic {conn.topic} also carries {typename} (first seen as {self.types[conn.topic]}); "
                    "those messages are skipped (counted in ingest.json: topics.<topic>.skipped)"
                )
                self.other_type[cid] = 0
                self.by_conn[cid] = None
                return None
            self.by_conn[cid] = existing
            return existing
        w = self._new_writer(conn)
        self.by_conn[cid] = w
        return w

    def _new_writer(self, conn: Connection) -> TopicWriter:
        if not conn.msgtype:
            raise FormatError(
                f"topic {conn.topic} has no message type",
                path=self.source.path,
                fix="record the log with schemas (ROS 2 mcap storage writes them)",
            )
        registry = self.registries[conn.encoding]
        typename = registry.add(conn, path=self.source.path)
        decoder = TopicDecoder(registry.store, typename, cdr=conn.encoding == "cdr")
        key = topic_key(conn.topic)
        while key in self.keys.values():
            key += "_"
        self.keys[conn.topic] = key
        self.types[conn.topic] = typename
        meta = {
            **self.base_meta,
            "topic": conn.topic,
            "msgtype": normalize_type(conn.msgtype),
            "encoding": conn.encoding,
            "definition": conn.msgdef or registry.definition(typename),
        }
        w = TopicWriter(self.tmp / f"{key}.parquet", decoder, meta, conn.topic, self.queue)
        self.writers[conn.topic] = w
        return w

    def add(self, batch: Batch) -> None:
        n = len(batch)
        if n == 0:
            return
        conn = batch.conn
        if int(conn.min()) == int(conn.max()):
            groups = [np.arange(n)]
        else:
            order = np.argsort(conn, kind="stable")
            groups = np.split(order, np.flatnonzero(np.diff(conn[order])) + 1)
        for rows in groups:
            cid = int(conn[rows[0]])
            w = self.writer(cid)
            if w is not None:
                w.add(batch.buf, batch.start[rows], batch.length[rows], batch.time[rows])
            elif cid in self.other_type:
                self.other_type[cid] += len(rows)
            elif cid in self.unnamed:
                self.unnamed[cid] += len(rows)

    def finish(self, sha: str) -> None:
        """Empty topics (known connections without messages) get an empty file when their type resolves."""
        for cid, conn in sorted(self.source.connections.items()):
            if cid in self.by_conn or conn.topic in self.writers or not self.selection.wants(conn.topic):
                continue
            try:
                self.writer(cid)
            except FormatError as err:
                self.by_conn[cid] = None
                self.source.state.warn(
                    f"topic {conn.topic} has no messages and no usable definition ({err.what}); not written",
                    incomplete=False,
                )
        for w in self.writers.values():  # every last row group queued first: they encode side by side
            w.flush()
        for w in self.writers.values():
            w.close({"source_sha256": sha})
            if w.decoder.dropped:
                self.source.state.warn(
                    f"topic {w.topic}: {w.decoder.dropped} message(s) do not decode as "
                    f"{self.types[w.topic]} ({w.decoder.drop_reason}); dropped them, kept the other "
                    f"{w.count}"
                )
            if w.failure:
                self.source.state.warn(
                    f"topic {w.topic}: messages do not match the definition of "
                    f"{self.types[w.topic]} ({w.failure}); kept as raw bytes in column "
                    "'raw'",
                    incomplete=False,
                )


def ingest_source(
    source: LogSource,
    dest: Path,
    *,
    session: str,
    keys: dict[str, Any],
    digest: Callable[[], str],
    msg_dirs: list[Path],
    strict: bool,
    progress: bool,
    replace: bool = False,
    selection: Selection | None = None,
) -> IngestResult:
    """Ingest an open log into ``dest`` (the session folder), atomically.

    ``selection``: the topics and log-time range to ingest (everything by default); the reader skips the
    chunks that hold none of it, and ingest.json records it (``selection``).

    ``digest`` gives the SHA-256 of the log's files (hashed alongside, see :mod:`ladpipe.ingest.digest`).
    A folder there that another log wrote (another path and other bytes) is an error unless ``replace``.
    One session is ingested by one run at a time (a lock file ``.<session>.lock`` beside its folder): a
    second run waits, then finds what the first wrote, so two logs under one id never silently become one.
    """
    state = source.state
    selection = Selection() if selection is None else selection
    first_ns = source.first_time() if selection.start is not None or selection.end is not None else None
    resolved = selection.resolve(first_ns)
    with ExitStack() as stack:
        stack.enter_context(exclusive(dest.parent / f".{dest.name}.lock", what=f"session {session!r}"))
        tmp = stack.enter_context(atomic_dir(dest, inputs=[source.path]))
        tmp.chmod(0o755)
        queue = WriteQueue()
        stack.callback(queue.close)
        base_meta = {k: "" if v is None else str(v) for k, v in keys.items()}
        base_meta.update(
            {
                "session": session,
                "source_path": source.path,
                "source_format": source.format,
                "ladpipe_version": __version__,
                "schema_version": str(SCHEMA_VERSION),
            }
        )
        run = _Session(source, tmp, msg_dirs=msg_dirs, base_meta=base_meta, queue=queue, selection=resolved)
        bar = stack.enter_context(progress_bar(f"ingest {session}", source.size, enabled=progress))
        stack.enter_context(_young_gc_only())
        since_gc = 0
        for batch in source.batches(resolved):
            _check_strict(source, strict)
            run.add(batch)
            bar(batch.nbytes_read)
            since_gc += batch.nbytes_read
            if since_gc >= GC_BYTES:
                gc.collect(1)
                since_gc = 0
        _check_strict(source, strict)
        sha = digest()
        if not replace:
            _check_same_log(dest, source.path, sha)
        run.finish(sha)
        present = {conn.topic for conn in source.connections.values()}
        absent = sorted(t for t in selection.topics or () if t not in present)
        if absent and selection.origin == "--topics":  # a protocol's optional topics (/tf, flags) go unsaid
            state.warn(f"selected topic(s) {', '.join(absent)} are not in the log", incomplete=False)
        _check_strict(source, strict)
        steps = run.clock_steps()
        if steps:
            worst = max(before - after for topic_steps in steps.values() for before, after in topic_steps)
            state.warn(
                f"the recorder's log clock went back {sum(map(len, steps.values()))} time(s) while it recorded (by up "
                f"to {worst / 1e9:.3g} s, on {', '.join(sorted(steps))}); sync fails the session unless "
                "--allow-clock-faults (counted in ingest.json: topics.<topic>.log_clock_back)"
            )
            _check_strict(source, strict)
        topics = {
            t: {
                "key": run.keys[t],
                "type": run.types[t],
                "count": w.count,
                "dropped": w.decoder.dropped,
                "skipped": run.skipped(t),
                "log_clock_back": [list(step) for step in steps.get(t, [])],
                "first_ns": w.first_ns,
                "last_ns": w.last_ns,
                "file": f"{run.keys[t]}.parquet",
            }
            for t, w in sorted(run.writers.items())
        }
        doc = {
            "session": session,
            "keys": dict(keys),
            "source": {"path": source.path, "sha256": sha, "format": source.format},
            "complete": state.complete,
            "warnings": list(state.warnings),
            "topics": topics,
            "selection": selection.to_json(first_ns),
            "unnamed_topics": run.unnamed_topics(),
            "ladpipe_version": __version__,
            "schema_version": SCHEMA_VERSION,
        }
        json.dumps(doc, allow_nan=False)
        queue.drain()
        write_json(tmp / "ingest.json", doc)
        (tmp / "ingest.json").chmod(0o644)
    for text in state.warnings:
        print(f"warning: {source.path}: {text}", file=sys.stderr)
    messages = sum(w.count for w in run.writers.values())
    return IngestResult(session, messages, len(run.writers), dest, state.complete, list(state.warnings))


@contextmanager
def _young_gc_only() -> Iterator[None]:
    """Automatic garbage collection off while batches stream (re-enabled after, if it was on).

    Reading a .db3 builds 3 Python objects per message; with collection on, the survivors of each fetch
    trigger full collections over every imported object (``benchmarks/results/ingest_encoding.md``). The loop
    instead collects the young generations every ``GC_BYTES`` read, so any cycles freed stay bounded.
    """
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def _check_same_log(dest: Path, path: str, sha: str) -> None:
    """Refuse to overwrite a session folder written from a different log (neither its path nor its bytes)."""
    try:
        doc = read_json(dest / "ingest.json", fix="pass --replace to overwrite it", missing_ok=True, error=FormatError)
        old = doc["source"]
        old_path, old_sha = str(old["path"]), str(old["sha256"])
    except (FormatError, KeyError, TypeError):
        return  # nothing committed there (or not ours to judge): the swap replaces it as before
    if old_sha == sha or Path(old_path).resolve() == Path(path).resolve():
        return
    raise FormatError(
        f"session {dest.name!r} was already ingested from another log, {old_path}",
        path=path,
        fix="give this log its own session name, or pass --replace to overwrite that session",
    )


def _check_strict(source: LogSource, strict: bool) -> None:
    if strict and not source.state.complete:
        raise FormatError(
            source.state.warnings[-1], path=source.path, fix="drop --strict to keep every complete message"
        )
