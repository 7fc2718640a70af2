"""ROS 2 sqlite3 storage (``.db3``, also zstd file-compressed ``.db3.zstd``), read straight with sqlite3.

Connections come from the ``topics`` table (QoS ignored: rosbags' QoS matching is what makes it yield
nothing from some folders), definitions from ``message_definitions`` when the file has one. The file is
opened read-only and immutable, so stray ``-wal``/``-shm`` files and read-only folders are fine. Messages
are fetched as Arrow batches by the ADBC sqlite driver on a background thread, while the previous ones decode.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import quote

import numpy as np
import numpy.typing as npt

from ladpipe.errors import FormatError
from ladpipe.ingest.chunks import background
from ladpipe.ingest.model import Batch, Connection, LogReader, Selection

if TYPE_CHECKING:
    import pyarrow as pa

__all__ = ["MAGIC", "Db3Source"]

MAGIC = b"SQLite format 3\x00"

FETCH = 8_192  # rows per Arrow batch (3 MB of benchmark messages); one batch waits ahead of the decoder
_NON_ROS = ("json", "protobuf", "flatbuffer", "cbor", "msgpack")


class Db3Source(LogReader):
    """A ROS 2 sqlite3 storage file as batches of raw messages. A selection becomes the query's ``WHERE``
    on topic id and timestamp, so sqlite reads only the rows selected."""

    format = "db3"
    magic = MAGIC
    label = "a ROS 2 sqlite3 storage file"

    def __init__(self, path: Path, *, shown: Path | None = None, cleanup: Path | None = None) -> None:
        super().__init__(path, shown=shown, cleanup=cleanup)
        self._file = path
        try:
            self._db = sqlite3.connect(_uri(path), uri=True)
            tables = {r[0] for r in self._db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        except sqlite3.Error as err:
            self._f.close()
            raise FormatError(
                f"cannot open sqlite3 storage: {err}",
                path=self.path,
                fix="the file is damaged or not a ROS 2 bag",
            ) from err
        if not {"topics", "messages"} <= tables:
            self._db.close()
            self._f.close()
            raise FormatError(
                "sqlite3 file without topics/messages tables: not a ROS 2 bag",
                path=self.path,
                fix="pass a ROS 2 .db3 storage file",
            )
        self._listed: set[int] = set()  # every id of the topics table, also those skipped
        self._conns = self._connections("message_definitions" in tables)
        indexes = self._db.execute("SELECT sql FROM sqlite_master WHERE type='index' AND tbl_name='messages'")
        self._ordered = any("timestamp" in (row[0] or "") for row in indexes)

    def _connections(self, has_defs: bool) -> dict[int, Connection]:
        cols = {r[1] for r in self._db.execute("PRAGMA table_info(topics)")}
        fmt = "serialization_format" if "serialization_format" in cols else "'cdr'"
        defs: dict[str, tuple[str, str]] = {}
        if has_defs:
            for typ, enc, text in self._db.execute(
                "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"
            ):
                defs[typ] = (enc, text or "")
        conns: dict[int, Connection] = {}
        for cid, name, typ, ser in self._db.execute(f"SELECT id, name, type, {fmt} FROM topics ORDER BY id"):
            self._listed.add(int(cid))
            if ser != "cdr":
                if ser in _NON_ROS:
                    self.state.warn(
                        f"topic {name}: serialization {ser!r} is not ROS; skipped", incomplete=False
                    )
                    continue
                raise FormatError(
                    f"topic {name}: serialization format {ser!r} is not supported",
                    path=self.path,
                    fix="ladpipe reads ROS 2 CDR (and ROS 1) messages; re-record with rmw cdr",
                )
            enc, text = defs.get(typ, ("", ""))
            kind = {"ros2msg": "msg", "ros2idl": "idl"}.get(enc, "none")
            if kind == "msg" and any(line.strip() == "---" for line in text.splitlines()):
                kind = "srv"
            conns[cid] = Connection(cid, name, typ, "cdr", text, kind)  # type: ignore[arg-type]
        return conns

    def close(self) -> None:
        self._db.close()
        super().close()

    def first_time(self) -> int | None:
        try:
            row = self._db.execute("SELECT MIN(timestamp) FROM messages").fetchone()
        except sqlite3.Error:
            return None
        return None if row is None or row[0] is None else int(row[0])

    def _batches(self, selection: Selection) -> Iterator[Batch]:
        """Messages in log-time order, fetched on a background thread (the driver reads without the GIL)."""
        return background(self._fetch(selection), depth=1)

    def _where(self, selection: Selection) -> str:
        """The query's condition for ``selection``: its topics' rows in its time range, and every row of a
        topic id the topics table does not list (counted as unplaced, as without a selection)."""
        if selection.everything:
            return ""
        wanted = [f"topic_id IN ({', '.join(str(c) for c in sorted(selection.ids(self._conns)))})"]
        if selection.start is not None:
            wanted.append(f"timestamp >= {int(selection.start.ns)}")
        if selection.end is not None:
            wanted.append(f"timestamp <= {int(selection.end.ns)}")
        listed = ", ".join(str(c) for c in sorted(self._listed))
        return f" WHERE ({' AND '.join(wanted)}) OR topic_id NOT IN ({listed})"

    def _fetch(self, selection: Selection) -> Iterator[Batch]:
        """The messages as Arrow batches from the ADBC sqlite driver: no Python object per row.

        The stdlib's ``sqlite3`` builds a tuple and a bytes object per row, holding the GIL; ADBC's blobs arrive
        as one buffer with offsets: a third of the fetch time (``benchmarks/results/ingest_encoding.md``).
        """
        import adbc_driver_manager
        import adbc_driver_sqlite
        import pyarrow as pa

        order = "timestamp, id" if self._ordered else "id"
        wanted = np.fromiter(self._conns, dtype=np.int64)
        listed = np.fromiter(self._listed, dtype=np.int64)
        unlisted: dict[int, int] = {}
        try:
            with (
                adbc_driver_sqlite.connect(_uri(self._file)) as db,
                adbc_driver_manager.AdbcConnection(db) as conn,
                adbc_driver_manager.AdbcStatement(conn) as stmt,
            ):
                stmt.set_options(**{adbc_driver_sqlite.StatementOptions.BATCH_ROWS.value: str(FETCH)})
                stmt.set_sql_query(
                    f"SELECT topic_id, timestamp, data FROM messages{self._where(selection)} ORDER BY {order}"
                )
                stream, _ = stmt.execute_query()
                with pa.RecordBatchReader._import_from_c(stream.address) as reader:
                    for rb in reader:
                        if rb.num_rows:
                            yield _batch(rb, wanted, listed, unlisted)
        except (adbc_driver_manager.Error, pa.ArrowException, OSError) as err:
            reason = str(err).splitlines()[0].removeprefix("INVALID_ARGUMENT: ").removeprefix("[SQLite] ")
            self.state.warn(f"sqlite3 storage is damaged after some messages ({reason}); kept what was read")
        self.state.warn_unplaced(unlisted, "topic id(s)", "the topics table does not list")


def _uri(path: Path) -> str:
    """A read-only, immutable sqlite URI for ``path`` (``?``, ``#`` and ``%`` in names escaped)."""
    return f"file:{quote(str(path))}?mode=ro&immutable=1"


def _batch(
    rb: pa.RecordBatch, wanted: npt.NDArray[np.int64], listed: npt.NDArray[np.int64], unlisted: dict[int, int]
) -> Batch:
    """One Arrow batch of (topic_id, timestamp, data) as a :class:`Batch` over the blob buffer (no copy); rows
    of topic ids the topics table does not list are counted into ``unlisted`` (per id)."""
    import pyarrow as pa

    conn = rb.column(0).to_numpy().astype(np.int64, copy=False)
    stray = ~np.isin(conn, listed)
    if stray.any():
        for cid, n in zip(*np.unique(conn[stray], return_counts=True), strict=True):
            unlisted[int(cid)] = unlisted.get(int(cid), 0) + int(n)
    time = rb.column(1).to_numpy().astype(np.int64, copy=False)
    data = rb.column(2)
    if not pa.types.is_binary(data.type):
        data = data.cast(pa.binary())
    n, off = len(data), data.offset
    _validity, offsets_buf, data_buf = data.buffers()
    offsets = np.frombuffer(offsets_buf, dtype=np.int32)[off : off + n + 1].astype(np.int64)
    buf = np.frombuffer(data_buf, dtype=np.uint8) if data_buf is not None else np.zeros(0, np.uint8)
    start, length = offsets[:-1], np.diff(offsets)
    keep = np.isin(conn, wanted)
    return Batch(buf, conn[keep], time[keep], start[keep], length[keep], int(length.sum())).sort()
