"""A chunk-level ROS 1 bag (v2.0) reader with flat memory: one chunk decompressed at a time.

The bag's index (chunk infos) orders chunks by start time, so chunks stored out of time order still come
out in order; the index records after each chunk locate its messages with numpy. A bag whose recorder died
(no index, or cut mid-chunk) keeps every complete message. Index records whose ``data_len`` disagrees with
their count (early rosbag writers) are read by count, as the C++ reader does.
"""

from __future__ import annotations

import bisect
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ladpipe.errors import FormatError
from ladpipe.ingest.chunks import (
    Buffer,
    UnknownCompressionError,
    decompress,
    decompress_partial,
    prefetch,
    take_u32,
    tiles,
)
from ladpipe.ingest.fileview import FileView
from ladpipe.ingest.model import Batch, Connection, LogReader, Selection

__all__ = ["BagSource", "parse_header", "records"]

MAGIC = b"#ROSBAG V2.0\n"
OP_MSG, OP_BAGHEADER, OP_INDEX, OP_CHUNK, OP_CHUNKINFO, OP_CONN = 0x02, 0x03, 0x04, 0x05, 0x06, 0x07
_U32 = struct.Struct("<I")
_CHUNK_OP = b"\x04\x00\x00\x00op=\x05"  # the op field of a chunk record's header
_CHUNK_HEADER_MAX = 256
_SEARCH = 1 << 20
_OPS = (OP_MSG, OP_BAGHEADER, OP_INDEX, OP_CHUNK, OP_CHUNKINFO, OP_CONN)


def parse_header(buf: bytes | memoryview) -> dict[str, bytes]:
    """The ``name=value`` fields of a ROS 1 record header."""
    fields: dict[str, bytes] = {}
    pos, n = 0, len(buf)
    while pos + 4 <= n:
        (ln,) = _U32.unpack_from(buf, pos)
        item = bytes(buf[pos + 4 : pos + 4 + ln])
        pos += 4 + ln
        key, sep, value = item.partition(b"=")
        if sep:
            fields[key.decode("ascii", "replace")] = value
    return fields


def records(buf: Buffer, pos: int = 0) -> Iterator[tuple[dict[str, bytes], int, int]]:
    """``(header fields, data offset, data length)`` of each complete record in ``buf`` from ``pos`` on.

    Records are ``<header length><header><data length><data>`` (ROS bag formats 1.2 and 2.0 alike). The walk
    stops at the first record cut short; the end of the last record yielded (data offset + length) is where
    the complete ones end.
    """
    n = len(buf)
    mv = memoryview(buf)
    while pos + 8 <= n:
        (hl,) = _U32.unpack_from(buf, pos)
        if pos + 8 + hl > n:
            return
        (dl,) = _U32.unpack_from(buf, pos + 4 + hl)
        body = pos + 8 + hl
        if body + dl > n:
            return
        yield parse_header(mv[pos + 4 : pos + 4 + hl]), body, dl
        pos = body + dl


def _time(value: bytes) -> int:
    sec, nsec = struct.unpack("<II", value[:8])
    return int(sec) * 1_000_000_000 + int(nsec)


@dataclass
class _Chunk:
    pos: int
    data_off: int
    data_len: int
    compression: str
    size: int
    start_time: int = 0
    end_time: int | None = None  # from the bag's chunk info (None without one)
    index: list[tuple[int, int, int]] | None = None  # (conn, count, file offset of entries)
    partial: bool = False


class BagSource(LogReader):
    """A ROS 1 bag as batches of raw messages (see module doc). A selection skips the chunks whose index
    records list no selected connection, or whose chunk info puts them outside the time range; a chunk
    without index records is read."""

    format = "bag"
    magic = MAGIC
    label = "a ROS 1 bag v2.0"

    def __init__(self, path: Path, *, shown: Path | None = None, cleanup: Path | None = None) -> None:
        super().__init__(path, shown=shown, cleanup=cleanup)
        self._map: FileView | None = None
        self._chunks: list[_Chunk] = []
        self.expected: dict[int, int] = {}
        self._scan()
        self.state.count_chunks(c.compression for c in self._chunks)
        self._map = FileView(self._f, self.path)

    def _read(self, pos: int, n: int) -> bytes:
        self._f.seek(pos)
        return self._f.read(n)

    def _record(self, pos: int) -> tuple[dict[str, bytes], int, int, int] | None:
        """(header, data offset, data length, end) of the record at ``pos``; None if cut off."""
        head = self._read(pos, 4)
        if len(head) < 4:
            return None
        (hl,) = _U32.unpack(head)
        if pos + 8 + hl > self._size:
            return None
        hdr = self._read(pos + 4, hl + 4)
        if len(hdr) < hl + 4:
            return None
        (dl,) = _U32.unpack_from(hdr, hl)
        data_off = pos + 8 + hl
        return parse_header(memoryview(hdr)[:hl]), data_off, dl, data_off + dl

    def _connection(self, hdr: dict[str, bytes], data: bytes) -> None:
        cid = _U32.unpack(hdr["conn"])[0]
        if cid in self._conns:
            return
        fields = parse_header(data)
        topic = (fields.get("topic") or hdr.get("topic") or b"").decode("utf-8", "replace")
        self._conns[cid] = Connection(
            cid,
            topic,
            fields.get("type", b"").decode("utf-8", "replace"),
            "ros1",
            fields.get("message_definition", b"").decode("utf-8", "replace"),
            "msg",
        )

    def _scan(self) -> None:
        first = self._record(13)
        if first is None or first[0].get("op") != bytes([OP_BAGHEADER]):
            raise FormatError(
                "ROS 1 bag without a bag header record",
                path=self.path,
                fix="the file is damaged; try `rosbag reindex`",
            )
        index_pos = struct.unpack("<Q", first[0].get("index_pos", b"\0" * 8).ljust(8, b"\0")[:8])[0]
        infos = self._read_index(index_pos) if 13 < index_pos <= self._size else None
        limit = self._size
        if infos is None:
            self.state.warn("bag has no index (its recorder did not close it); kept every complete message")
        else:
            limit = index_pos
        starts = sorted(infos or {})
        pos = first[3]
        if starts and not starts[0] <= pos <= starts[-1] and pos != limit:
            self.state.warn(
                f"bag header record ends at byte {pos}, outside the chunks its index lists (its lengths are "
                f"damaged); read the chunks from byte {starts[0]}",
                incomplete=False,
            )
            pos = starts[0]
        while pos < limit:
            rec = self._record(pos)
            op = rec[0].get("op", b"\0")[0] if rec is not None else 0
            if rec is None or rec[3] > limit or op not in _OPS:
                resume = self._resync(pos, starts)
                if resume is None and rec is not None and rec[3] <= self._size:
                    self.state.warn(f"bag record at byte {pos} is damaged; kept every message before it")
                    break
                if resume is None:
                    self._cut(pos, rec)
                    break
                self.state.warn(
                    f"bag record at byte {pos} is damaged; read on from the chunk at byte {resume}",
                    incomplete=not starts,
                )
                pos = resume
                continue
            fields, data_off, dl, end = rec
            if op == OP_CHUNK:
                comp = fields.get("compression", b"none").decode("ascii", "replace")
                size = _U32.unpack(fields.get("size", b"\0\0\0\0")[:4].ljust(4, b"\0"))[0]
                self._chunks.append(_Chunk(pos, data_off, dl, comp, size, index=[]))
            elif op == OP_INDEX:
                count = _U32.unpack(fields["count"])[0]
                conn = _U32.unpack(fields["conn"])[0]
                if self._chunks and self._chunks[-1].index is not None:
                    self._chunks[-1].index.append((conn, count, data_off))
                end = data_off + 12 * count  # data_len is wrong in some early bags; count is not
            elif op == OP_CONN:
                self._connection(fields, self._read(data_off, dl))
            pos = end
        for chunk in self._chunks:
            chunk.start_time, chunk.end_time = (infos or {}).get(chunk.pos, (0, None))
        if infos and len(infos) == len(self._chunks):
            self._chunks.sort(key=lambda c: (c.start_time, c.pos))

    def _read_index(self, index_pos: int) -> dict[int, tuple[int, int | None]] | None:
        """The index after the chunks: connections, and each chunk's start and end time by position.

        None if nothing there parses as an index record (the bag's ``index_pos`` is damaged). Each chunk
        info's message counts add up to :attr:`expected`, checked against what the chunks held.
        """
        infos: dict[int, tuple[int, int | None]] = {}
        pos, seen = index_pos, False
        while pos < self._size:
            rec = self._record(pos)
            op = rec[0].get("op", b"\0")[0] if rec is not None else 0
            if rec is None or rec[3] > self._size or op not in (OP_CONN, OP_CHUNKINFO):
                if not seen:
                    return None
                self.state.warn(f"bag index is cut off at byte {pos} of {self._size}; every message kept")
                break
            seen = True
            fields, data_off, dl, end = rec
            if op == OP_CONN:
                self._connection(fields, self._read(data_off, dl))
            elif op == OP_CHUNKINFO and "chunk_pos" in fields and "start_time" in fields:
                last = _time(fields["end_time"]) if len(fields.get("end_time", b"")) >= 8 else None
                infos[struct.unpack("<Q", fields["chunk_pos"][:8].ljust(8, b"\0"))[0]] = (
                    _time(fields["start_time"]), last)
                counts = np.frombuffer(self._read(data_off, dl)[: dl - dl % 8], dtype="<u4").reshape(-1, 2)
                for conn, count in counts.tolist():
                    self.expected[conn] = self.expected.get(conn, 0) + count
            pos = end
        return infos if seen or pos == self._size else None

    def _resync(self, pos: int, starts: list[int]) -> int | None:
        """Where reading goes on after a damaged record at ``pos``: the next chunk the index lists or,
        without an index, the next place after it where a chunk record's header parses."""
        if starts:
            k = bisect.bisect_right(starts, pos)
            return starts[k] if k < len(starts) else None
        at = pos + 1
        while at < self._size:
            buf = self._read(at, _SEARCH + 64)
            k = buf.find(_CHUNK_OP)
            while 0 <= k < _SEARCH:
                for start in range(max(pos + 1, at + k - _CHUNK_HEADER_MAX), at + k):
                    if self._is_chunk(start):
                        return start
                k = buf.find(_CHUNK_OP, k + 1)
            at += _SEARCH
        return None

    def _is_chunk(self, pos: int) -> bool:
        """Whether a whole chunk record header, with its compression and size, parses at ``pos``."""
        head = self._read(pos, 4)
        if len(head) < 4 or _U32.unpack(head)[0] > _CHUNK_HEADER_MAX:
            return False
        rec = self._record(pos)
        if rec is None or rec[3] > self._size:
            return False
        fields = rec[0]
        return fields.get("op") == bytes([OP_CHUNK]) and "compression" in fields and len(fields.get("size", b"")) == 4

    def _cut(self, pos: int, rec: tuple[dict[str, bytes], int, int, int] | None) -> None:
        if rec is not None and rec[0].get("op", b"\0")[0] == OP_CHUNK:
            fields, data_off, _dl, _end = rec
            comp = fields.get("compression", b"none").decode("ascii", "replace")
            self._chunks.append(_Chunk(pos, data_off, max(0, self._size - data_off), comp, 0, partial=True))
            what = "a chunk"
        else:
            what = "a record"
        self.state.warn(
            f"bag is cut off inside {what} at byte {pos} of {self._size} (recorder stopped?); "
            "kept every complete message"
        )

    def first_time(self) -> int | None:
        """The earliest chunk start the index lists, else the first message of the first chunk."""
        starts = [c.start_time for c in self._chunks if c.end_time is not None]
        if starts:
            return min(starts)
        for chunk in self._chunks[:1]:
            _chunk, data, _entries, _error = self._load(chunk)
            if data is None:
                return None
            times = self._walk(data).time
            return int(times.min()) if len(times) else None
        return None

    def _skip(self, chunk: _Chunk, selection: Selection) -> int | None:
        """The message count of ``chunk`` if its index records show it holds no selected message (None:
        read it)."""
        if not chunk.index or chunk.partial or any(conn not in self._conns for conn, _n, _pos in chunk.index):
            return None
        total = sum(n for _conn, n, _pos in chunk.index)
        if chunk.end_time is not None and not selection.overlaps(chunk.start_time, chunk.end_time):
            return total
        if any(n and selection.wants(self._conns[conn].topic) for conn, n, _pos in chunk.index):
            return None
        return total

    def _batches(self, selection: Selection) -> Iterator[Batch]:
        found = 0
        chunks = self._chunks
        if not selection.everything:
            kept = []
            for chunk in chunks:
                skipped = self._skip(chunk, selection)
                if skipped is None:
                    kept.append(chunk)
                else:
                    found += skipped
            chunks = kept
        for chunk, data, entries, error in prefetch(self._load, chunks):
            if error == "unknown":
                raise FormatError(
                    f"chunk at byte {chunk.pos} uses unknown compression {chunk.compression!r}",
                    path=self.path,
                    fix="recompress the bag with `rosbag compress`",
                )
            if data is None:
                self.state.skipped_chunks += 1
                self.state.warn(
                    f"chunk at byte {chunk.pos} does not decompress ({error}); skipped its messages"
                )
                continue
            batch = self._indexed(chunk, data, entries) if chunk.index and not chunk.partial else None
            if batch is None:
                batch = self._walk(data)
            batch.nbytes_read = chunk.data_len
            found += len(batch)
            del data
            yield batch.sort()
            del batch
        expected = sum(self.expected.values())
        if found < expected:
            self.state.warn(
                f"bag index lists {expected} messages but its chunks hold {found}; kept those "
                f"{found}, {expected - found} are lost"
            )

    def _pread(self, pos: int, n: int) -> bytes:
        """``n`` bytes at ``pos`` (fewer at the end of the file); thread-safe."""
        assert self._map is not None
        return self._map.view(pos, n)

    def _load(self, chunk: _Chunk) -> tuple[_Chunk, Buffer | None, list[Buffer], str]:
        """Read and decompress a chunk and read its index entries (on the prefetch thread: no state)."""
        raw = self._pread(chunk.data_off, chunk.data_len)
        entries: list[Buffer] = [self._pread(pos, 12 * count) for _conn, count, pos in chunk.index or []]
        try:
            data = (
                decompress_partial(raw, chunk.compression)
                if chunk.partial
                else decompress(raw, chunk.compression, chunk.size)
            )
        except UnknownCompressionError:
            return chunk, None, entries, "unknown"
        except Exception as err:
            return chunk, None, entries, type(err).__name__
        return chunk, data, entries, ""

    def _indexed(self, chunk: _Chunk, data: Buffer, raw_entries: list[Buffer]) -> Batch | None:  # noqa: PLR0911  one exit per bad index
        assert chunk.index is not None
        conns: list[npt.NDArray[np.int64]] = []
        times: list[npt.NDArray[np.int64]] = []
        offs: list[npt.NDArray[np.int64]] = []
        for (conn, count, _pos), raw in zip(chunk.index, raw_entries, strict=True):
            if conn not in self._conns:
                return None
            if len(raw) != 12 * count:
                return None
            entries = np.frombuffer(raw, dtype="<u4")
            entries = entries.reshape(count, 3).astype(np.int64)
            conns.append(np.full(count, conn, dtype=np.int64))
            times.append(entries[:, 0] * 1_000_000_000 + entries[:, 1])
            offs.append(entries[:, 2])
        buf = np.frombuffer(data, dtype=np.uint8)
        conn_a, time, off = np.concatenate(conns), np.concatenate(times), np.concatenate(offs)
        if len(off) == 0:
            return None if len(buf) else Batch(buf, conn_a, time, off, off.copy())
        if int(off.max()) + 8 > len(buf):
            return None
        hl = take_u32(buf, off)
        if int((off + 8 + hl).max()) > len(buf):
            return None
        length = take_u32(buf, off + 4 + hl)
        start = off + 8 + hl
        if int((start + length).max()) > len(buf) or not tiles(off, 8 + hl + length, len(buf)):
            return None
        order = np.lexsort((off, time))
        return Batch(buf, conn_a[order], time[order], start[order], length[order])

    def _walk(self, data: Buffer) -> Batch:
        conn: list[int] = []
        time: list[int] = []
        start: list[int] = []
        length: list[int] = []
        mv = memoryview(data)
        for fields, body, dl in records(data):
            op = fields.get("op", b"\0")[0]
            if op == OP_MSG:
                cid = _U32.unpack(fields["conn"])[0]
                if cid in self._conns:
                    conn.append(cid)
                    time.append(_time(fields["time"]))
                    start.append(body)
                    length.append(dl)
            elif op == OP_CONN:
                self._connection(fields, bytes(mv[body : body + dl]))
        return Batch(
            np.frombuffer(data, dtype=np.uint8),
            np.array(conn, dtype=np.int64),
            np.array(time, dtype=np.int64),
            np.array(start, dtype=np.int64),
            np.array(length, dtype=np.int64),
        )
