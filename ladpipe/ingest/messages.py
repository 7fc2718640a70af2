"""A log's messages one by one in log-time order, exactly as ingest decodes them: the front door for replay.

:class:`LogMessages` ingests the wanted topics of a log into a temporary session folder with
:func:`~ladpipe.ingest.session.ingest_source` (the same format detection, record walks, salvage of cut-off
files, type registry and decoders as ``ladpipe ingest``), then streams the Parquet rows back, merged across
topics by log time. So replay and ingest cannot disagree about a log: every message replay sees is a row
``ladpipe ingest`` writes, field for field (nested messages as dicts, arrays as lists, byte arrays as bytes),
and a log ingest refuses, replay refuses with the same one-line error. Only the wanted topics are read: the
reader skips the chunks that hold none of them, as ``ladpipe ingest --topics`` does. The folder is deleted
on exit.
"""

from __future__ import annotations

import heapq
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, NamedTuple

from ladpipe.errors import FormatError
from ladpipe.ingest.formats import open_log, session_name
from ladpipe.ingest.keys import items_per_row
from ladpipe.ingest.model import Selection
from ladpipe.io import read_json

__all__ = ["LogMessages", "Message"]

_ROWS = 4096  # rows read per Parquet batch and topic while merging


class Message(NamedTuple):
    """One message: its topic, its log (receive) time, and its ingested row (``log_time_ns``, ``stamp_ns``,
    the message's fields)."""

    topic: str
    log_time_ns: int
    row: dict[str, Any]


class LogMessages:
    """The messages of ``topics`` in ``path`` (any log ``ladpipe ingest`` reads), in log-time order.

    Use as a context manager; after entering, ``complete``, ``warnings`` and ``types`` (topic -> message
    type) say what the reader found, and iterating yields :class:`Message` s. Messages with the same log time
    come in the order of ``topics``. ``msg_dirs`` are folders of custom ``.msg`` files, as for ingest::

        with LogMessages("run.bag", ["/scan", "/tf_static"]) as log:
            for topic, t_ns, row in log:
                ...
    """

    def __init__(
        self, path: str | Path, topics: Sequence[str], *, msg_dirs: Sequence[str | Path] | None = None
    ) -> None:
        self.path, self.topics = Path(path), list(dict.fromkeys(topics))
        self.msg_dirs = [Path(p) for p in msg_dirs or []]
        self.complete = True
        self.warnings: list[str] = []
        self.types: dict[str, str] = {}
        self._files: dict[str, Path] = {}
        self._tmp: Path | None = None

    def __enter__(self) -> LogMessages:
        from ladpipe.ingest.session import ingest_source  # pyarrow: loaded only when a log is read

        source = open_log(self.path)
        self._tmp = Path(tempfile.mkdtemp(prefix="ladpipe-messages-"))
        try:
            dest = self._tmp / "session"
            result = ingest_source(
                source,
                dest,
                session=session_name(self.path),
                keys={},
                digest=lambda: "",  # the folder is read once and deleted: no hash needed
                msg_dirs=self.msg_dirs,
                strict=False,
                progress=False,
                selection=Selection(frozenset(self.topics), origin="replay"),
            )
            doc = read_json(dest / "ingest.json", fix="check the temporary folder's disk", error=FormatError)
        except BaseException:
            self._cleanup()
            raise
        finally:
            source.close()
        self.complete, self.warnings = result.complete, list(result.warnings)
        for topic, info in doc["topics"].items():
            self.types[topic] = str(info["type"])
            self._files[topic] = dest / str(info["file"])
        return self

    def __exit__(
        self, kind: type[BaseException] | None, err: BaseException | None, tb: TracebackType | None
    ) -> None:
        self._cleanup()

    def _cleanup(self) -> None:
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    @property
    def folder(self) -> Path:
        """The temporary session folder ingest wrote (``ingest.json`` and a Parquet file per topic read), for
        readers of whole streams (``ladpipe.sync.ingested.IngestedSession``); valid inside the ``with`` block."""
        if self._tmp is None:
            raise FormatError("messages read outside their `with` block", path=self.path, fix="use `with`")
        return self._tmp / "session"

    def counts(self) -> dict[str, int]:
        """Messages per topic read (topics the log lacks are absent)."""
        import pyarrow.parquet as pq

        return {t: pq.ParquetFile(f).metadata.num_rows for t, f in self._files.items()}

    def fields(self, topic: str) -> list[str]:
        """The top-level fields of ``topic``'s messages (empty where the log lacks the topic)."""
        import pyarrow.parquet as pq

        if topic not in self._files:
            return []
        return [n for n in pq.read_schema(self._files[topic]).names if n not in ("log_time_ns", "stamp_ns")]

    def items_per_message(self, topic: str, field: str) -> float:
        """The most items the list field ``field`` of ``topic`` holds per message, on average over each stored
        row group (:func:`ladpipe.ingest.keys.items_per_row`): known before a message is read."""
        return items_per_row(self._files[topic], field) if topic in self._files else 0.0

    def __iter__(self) -> Iterator[Message]:
        if self._tmp is None:
            raise FormatError("messages read outside their `with` block", path=self.path, fix="use `with`")
        streams = [self._rows(rank, t) for rank, t in enumerate(self.topics) if t in self._files]
        for _, _, message in heapq.merge(*streams):
            yield message

    def _rows(self, rank: int, topic: str) -> Iterator[tuple[int, int, Message]]:
        """``(log time, rank, message)`` of one topic, in its file's (log-time) order."""
        import pyarrow.parquet as pq

        with pq.ParquetFile(self._files[topic]) as f:
            for batch in f.iter_batches(batch_size=_ROWS):
                for row in batch.to_pylist():
                    t = int(row["log_time_ns"])
                    yield t, rank, Message(topic, t, row)
