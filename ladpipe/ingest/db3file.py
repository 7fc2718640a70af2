"""ROS 2 sqlite3 storage (``.db3``, also zstd file-compressed ``.db3.zstd``), read straight with sqlite3.

Connections come from the ``topics`` table (QoS ignored: rosbags' QoS matching is what makes it yield
nothing from some folders), definitions from ``message_definitions`` when the file has one. The file is
opened read-only and immutable, so stray ``-wal``/``-shm`` files and read-only folders are fine. Rows are
fetched on a background thread: sqlite3 walks its pages without the GIL while the previous rows decode.
"""

from __future__ import annotations

import shutil
import sqlite3
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import zstandard

from ladpipe.errors import FormatError
from ladpipe.ingest.chunks import background
from ladpipe.ingest.formats import SQLITE_MAGIC
from ladpipe.ingest.model import Batch, Connection, LogSource, SourceState

__all__ = ["Db3Source", "open_storage"]

FETCH = 8_192  # rows per fetch (3 MB of benchmark messages); one fetched batch waits ahead of the decoder
_NON_ROS = ("json", "protobuf", "flatbuffer", "cbor", "msgpack")


def open_storage(path: Path) -> LogSource:
    """Open a ``.db3``, or a zstd-compressed ``.db3.zstd`` / ``.mcap.zstd`` (decompressed to a temp file)."""
    with path.open("rb") as f:
        magic = f.read(16)
    if magic.startswith(SQLITE_MAGIC):
        return Db3Source(path)
    tmpdir = Path(tempfile.mkdtemp(prefix="ladpipe-"))
    inner = tmpdir / path.name.removesuffix(".zstd")
    try:
        with path.open("rb") as src, inner.open("wb") as dst:
            zstandard.ZstdDecompressor().copy_stream(src, dst)
        with inner.open("rb") as f:
            magic = f.read(16)
    except (zstandard.ZstdError, OSError) as err:
        shutil.rmtree(tmpdir, ignore_errors=True)
        raise FormatError(
            f"zstd-compressed file does not decompress: {err}",
            path=path,
            fix="the file is damaged; re-copy it",
        ) from err
    source: LogSource
    if magic.startswith(SQLITE_MAGIC):
        source = Db3Source(inner, shown=path, cleanup=tmpdir)
    elif magic.startswith(b"\x89MCAP"):
        from ladpipe.ingest.mcapfile import McapSource

        source = McapSource(inner)
        source.path = str(path)
        source.cleanup = tmpdir
    else:
        shutil.rmtree(tmpdir, ignore_errors=True)
        raise FormatError(
            "zstd file holds neither sqlite3 nor MCAP", path=path, fix="pass a ROS 2 storage file"
        )
    return source


class Db3Source:
    """A ROS 2 sqlite3 storage file as batches of raw messages."""

    format = "db3"

    def __init__(self, path: Path, *, shown: Path | None = None, cleanup: Path | None = None) -> None:
        self.path = str(shown or path)
        self.state = SourceState()
        self._cleanup = cleanup
        self._size = path.stat().st_size
        try:
            # check_same_thread off: batches() fetches on a background thread (one thread at a time)
            self._db = sqlite3.connect(f"file:{path}?mode=ro&immutable=1", uri=True, check_same_thread=False)
            tables = {r[0] for r in self._db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        except sqlite3.Error as err:
            raise FormatError(
                f"cannot open sqlite3 storage: {err}",
                path=self.path,
                fix="the file is damaged or not a ROS 2 bag",
            ) from err
        if not {"topics", "messages"} <= tables:
            self._db.close()
            raise FormatError(
                "sqlite3 file without topics/messages tables: not a ROS 2 bag",
                path=self.path,
                fix="pass a ROS 2 .db3 storage file",
            )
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

    @property
    def connections(self) -> dict[int, Connection]:
        return self._conns

    @property
    def size(self) -> int:
        return self._size

    def close(self) -> None:
        self._db.close()
        if self._cleanup is not None:
            shutil.rmtree(self._cleanup, ignore_errors=True)

    def batches(self) -> Iterator[Batch]:
        """Messages in log-time order, fetched on a background thread (sqlite3 steps without the GIL)."""
        return background(self._fetch(), depth=1)

    def _fetch(self) -> Iterator[Batch]:
        order = "timestamp, id" if self._ordered else "id"
        try:
            cur = self._db.execute(f"SELECT topic_id, timestamp, data FROM messages ORDER BY {order}")
            while rows := cur.fetchmany(FETCH):
                n = len(rows)
                conns, times, datas = zip(*rows, strict=True)
                del rows
                conn = np.array(conns, dtype=np.int64)
                time = np.array(times, dtype=np.int64)
                length = np.fromiter(map(len, datas), dtype=np.int64, count=n)
                start = np.zeros(n, dtype=np.int64)
                np.cumsum(length[:-1], out=start[1:])
                keep = np.isin(conn, np.fromiter(self._conns, dtype=np.int64))
                buf = np.frombuffer(b"".join(datas), dtype=np.uint8)
                batch = Batch(buf, conn[keep], time[keep], start[keep], length[keep], int(length.sum()))
                yield batch.sort()
        except sqlite3.DatabaseError as err:
            self.state.warn(f"sqlite3 storage is damaged after some messages ({err}); kept what was read")
