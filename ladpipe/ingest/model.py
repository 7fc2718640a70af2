"""The records every reader hands to the decoder: connections and batches of raw messages."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
import numpy.typing as npt

__all__ = ["Batch", "Connection", "LogSource", "SourceState"]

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


class LogSource(Protocol):
    """An open log: its connections, its size, and its messages as batches in (mostly) log-time order."""

    path: str
    format: str
    state: SourceState

    @property
    def connections(self) -> dict[int, Connection]: ...

    @property
    def size(self) -> int: ...

    def batches(self) -> Iterator[Batch]: ...

    def close(self) -> None: ...
