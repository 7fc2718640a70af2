"""What every reader shares: connections, batches of raw messages, the selection of what to read, and the
:class:`LogReader` base (path, handle, size, magic, close, iteration with a selection)."""

from __future__ import annotations

import shutil
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, BinaryIO, ClassVar, Literal, Protocol

import numpy as np
import numpy.typing as npt

from ladpipe.errors import FormatError

__all__ = [
    "CLOCK_STEP_NS",
    "Batch",
    "Bound",
    "Connection",
    "LogReader",
    "LogSource",
    "Selection",
    "SourceState",
    "clock_steps",
]

#: A log time this much earlier than the one before it on its connection, in the order the recorder wrote
#: them, is the recorder's clock stepping back (not the jitter of a busy recorder).
CLOCK_STEP_NS = 1_000_000_000

Encoding = Literal["cdr", "ros1"]


@dataclass(frozen=True)
class Connection:
    """One (topic, type) stream of a log, with its definition as stored in the log (``""`` if none)."""

    id: int
    topic: str
    msgtype: str
    encoding: Encoding
    msgdef: str = ""
    msgdef_format: Literal["msg", "idl", "srv", "none"] = "none"
    raw_encoding: str = ""


@dataclass
class Batch:
    """Raw messages in log-time order: message ``i`` is ``buf[start[i]:start[i] + length[i]]``."""

    buf: npt.NDArray[np.uint8]
    conn: npt.NDArray[np.int64]
    time: npt.NDArray[np.int64]
    start: npt.NDArray[np.int64]
    length: npt.NDArray[np.int64]
    nbytes_read: int = 0

    def __len__(self) -> int:
        return len(self.time)

    def sort(self) -> Batch:
        """The same messages, stably sorted by log time."""
        if len(self.time) < 2 or bool(np.all(self.time[1:] >= self.time[:-1])):
            return self
        order = np.argsort(self.time, kind="stable")
        return Batch(
            self.buf,
            self.conn[order],
            self.time[order],
            self.start[order],
            self.length[order],
            self.nbytes_read,
        )


@dataclass
class SourceState:
    """What a reader learnt while reading: completeness and warnings (for ingest.json)."""

    complete: bool = True
    warnings: list[str] = field(default_factory=list)
    skipped_chunks: int = 0
    chunks: dict[str, int] = field(default_factory=dict)  # chunks by compression ("none"), found at open
    file_compression: str = ""  # a whole-file compression (ROS 2 ``.db3.zstd`` / ``.mcap.zstd``)
    #: (connection, log time before, log time after) where the log clock went back, in the order written
    clock_steps: list[tuple[int, int, int]] = field(default_factory=list)

    def count_chunks(self, compressions: Iterable[str]) -> None:
        """Count the log's chunks by their compression (for ``ladpipe inspect``)."""
        for name in compressions:
            self.chunks[name] = self.chunks.get(name, 0) + 1

    def warn_unplaced(self, counts: dict[int, int], ids: str, unknown_to: str) -> None:
        """Warn (the log is incomplete) of messages skipped for naming ``ids`` (``"topic id(s)"``) that
        ``unknown_to`` (``"the topics table does not list"``); ``counts``: messages per id."""
        if not counts:
            return
        shown = ", ".join(str(k) for k in sorted(counts)[:5]) + (", ..." if len(counts) > 5 else "")
        self.warn(f"{sum(counts.values())} message(s) name {ids} {shown} that {unknown_to} (no topic or type to "
                  "decode them by); skipped")

    def warn(self, text: str, *, incomplete: bool = True) -> None:
        """Record a warning; by default it also marks the log incomplete."""
        self.warnings.append(text)
        if incomplete:
            self.complete = False


@dataclass(frozen=True)
class Bound:
    """One end of a time selection: ``ns`` on the log clock, absolute, or from the log's first message
    (``relative``)."""

    ns: int
    relative: bool = False

    def resolve(self, first_ns: int | None) -> int:
        """The bound as an absolute log time (a relative one counts from ``first_ns``, 0 without one)."""
        return self.ns + (first_ns or 0) if self.relative else self.ns


@dataclass(frozen=True)
class Selection:
    """Which messages to read: those of ``topics`` (every topic if None) logged in ``[start, end]``.

    A reader resolves relative bounds against its log's first message (:meth:`resolve`), skips whole chunks
    its indexes show hold nothing selected, and :meth:`keep` drops the other messages of the chunks it
    reads, so what comes out is exactly the selection whichever chunks were skipped.
    """

    topics: frozenset[str] | None = None
    start: Bound | None = None
    end: Bound | None = None
    #: Where the topic list came from (``"protocol <name>"``, ``"--topics"``), for ingest.json.
    origin: str = ""

    @property
    def everything(self) -> bool:
        return self.topics is None and self.start is None and self.end is None

    @property
    def relative(self) -> bool:
        return any(b is not None and b.relative for b in (self.start, self.end))

    def resolve(self, first_ns: int | None) -> Selection:
        """The same selection with absolute bounds (``first_ns``: the log's first log time)."""
        start = None if self.start is None else Bound(self.start.resolve(first_ns))
        end = None if self.end is None else Bound(self.end.resolve(first_ns))
        return replace(self, start=start, end=end)

    def wants(self, topic: str) -> bool:
        return self.topics is None or topic in self.topics

    def overlaps(self, first_ns: int, last_ns: int) -> bool:
        """Whether log times ``first_ns..last_ns`` (a chunk's, from its index) reach into the time range."""
        start = None if self.start is None else self.start.ns
        end = None if self.end is None else self.end.ns
        return (end is None or first_ns <= end) and (start is None or last_ns >= start)

    def ids(self, connections: dict[int, Connection]) -> set[int]:
        """The connection ids of the selected topics."""
        return {cid for cid, conn in connections.items() if self.wants(conn.topic)}

    def keep(self, batch: Batch, connections: dict[int, Connection]) -> Batch:
        """``batch`` without the messages outside the selection."""
        if self.everything or not len(batch):
            return batch
        mask = np.ones(len(batch), dtype=bool)
        if self.topics is not None:
            mask &= np.isin(batch.conn, np.fromiter(self.ids(connections), dtype=np.int64))
        if self.start is not None:
            mask &= batch.time >= self.start.ns
        if self.end is not None:
            mask &= batch.time <= self.end.ns
        if bool(mask.all()):
            return batch
        return Batch(batch.buf, batch.conn[mask], batch.time[mask], batch.start[mask], batch.length[mask],
                     batch.nbytes_read)

    def to_json(self, first_ns: int | None) -> dict[str, Any]:
        """The selection as ingest.json records it: topics (null: all), the time range asked for and the
        absolute log times it resolved to."""
        def bound(b: Bound | None) -> dict[str, Any] | None:
            if b is None:
                return None
            return {"given_s": b.ns / 1e9, "from": "log start" if b.relative else "absolute",
                    "log_time_ns": b.resolve(first_ns)}
        return {"topics": None if self.topics is None else sorted(self.topics), "origin": self.origin,
                "start": bound(self.start), "end": bound(self.end), "log_start_ns": first_ns}


def clock_steps(conn: npt.NDArray[np.int64], time: npt.NDArray[np.int64]) -> list[tuple[int, int, int]]:
    """``(connection, log time before, log time after)`` wherever a connection's log time goes back by more
    than :data:`CLOCK_STEP_NS` from one message to its next, in the order given (the order they were written)."""
    if len(time) < 2:
        return []
    order = np.argsort(conn, kind="stable")
    c, t = conn[order], time[order]
    hit = np.flatnonzero((c[1:] == c[:-1]) & (t[:-1] - t[1:] > CLOCK_STEP_NS))
    return [(int(c[i]), int(t[i]), int(t[i + 1])) for i in hit]


class LogSource(Protocol):
    """An open log: its connections, its size, and its messages as batches in (mostly) log-time order."""

    path: str
    state: SourceState

    @property
    def format(self) -> str: ...

    @property
    def connections(self) -> dict[int, Connection]: ...

    @property
    def size(self) -> int: ...

    def first_time(self) -> int | None: ...

    def batches(self, selection: Selection | None = None) -> Iterator[Batch]: ...

    def close(self) -> None: ...


class LogReader:
    """The skeleton every log file reader shares: it opens ``path``, checks the format's :attr:`magic` (one
    clear error otherwise), holds the handle, the size and the connections, and iterates the messages of a
    :class:`Selection` (resolved against :meth:`first_time`, then :meth:`keep` on what :meth:`_batches`
    reads). A format declares ``format``, ``magic`` and ``label`` and implements :meth:`_batches`."""

    format: ClassVar[str]
    magic: ClassVar[bytes]
    #: What the format is called in the bad-magic error.
    label: ClassVar[str]

    def __init__(self, path: Path, *, shown: Path | None = None, cleanup: Path | None = None) -> None:
        """Open ``path`` (shown in messages as ``shown``: a decompressed copy's original); ``cleanup``: a
        temporary folder holding that copy, deleted on :meth:`close`."""
        self.path = str(shown or path)
        self.cleanup = cleanup
        self.state = SourceState()
        self._conns: dict[int, Connection] = {}
        self._f: BinaryIO = path.open("rb")
        self._size = path.stat().st_size
        if self._f.read(len(self.magic)) != self.magic:
            self._f.close()
            raise FormatError(f"not {self.label} (bad magic)", path=self.path,
                              fix="pass a .mcap, .bag or .db3 log")

    @property
    def connections(self) -> dict[int, Connection]:
        return self._conns

    @property
    def size(self) -> int:
        return self._size

    def close(self) -> None:
        self._f.close()
        if self.cleanup is not None:
            shutil.rmtree(self.cleanup, ignore_errors=True)

    def first_time(self) -> int | None:
        """The log's first log time as its index tells it cheaply (None where it cannot: a relative bound
        then counts from 0)."""
        return None

    def batches(self, selection: Selection | None = None) -> Iterator[Batch]:
        """The messages of ``selection`` (all by default) in batches, in (mostly) log-time order."""
        selection = Selection() if selection is None else selection
        if selection.relative:
            selection = selection.resolve(self.first_time())
        for batch in self._batches(selection):
            yield selection.keep(batch, self.connections)

    def _batches(self, selection: Selection) -> Iterator[Batch]:
        """Batches holding at least the selected messages (chunks with none of them may be skipped)."""
        raise NotImplementedError
