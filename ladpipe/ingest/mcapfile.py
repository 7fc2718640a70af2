"""A chunk-level MCAP reader: fast on good files, tolerant of cut-off and corrupt ones.

One pass over the top-level records (seeking past chunk bodies) lists the chunks with their time ranges;
each chunk is then decompressed once, its CRC checked, and its messages located with the message index that
follows it (numpy over the index arrays) or, without one, by walking its records. A file cut short keeps
every complete message; a chunk whose CRC fails is skipped; both are recorded in :class:`SourceState`.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ladpipe.errors import FormatError
from ladpipe.ingest.chunks import (
    Buffer,
    UnknownCompressionError,
    crc32,
    decompress,
    decompress_partial,
    prefetch,
    take_u64,
    tiles,
)
from ladpipe.ingest.fileview import FileView
from ladpipe.ingest.model import Batch, Connection, LogReader, Selection, clock_steps

__all__ = ["MAGIC", "McapSource"]

MAGIC = b"\x89MCAP0\r\n"
OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_MSGINDEX, OP_DATAEND = 0x02, 3, 4, 5, 6, 7, 0x0F
OP_CHUNKINDEX, OP_STATISTICS = 0x08, 0x0B
_U8Q = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQ")
_CHUNK = struct.Struct("<QQQII")
_SEGMENT_MAX = 4 << 20
_ENCODINGS = {"cdr": "cdr", "ros1": "ros1"}
_NON_ROS = ("json", "protobuf", "flatbuffer", "cbor", "msgpack")
_FORMATS = {"ros2msg": "msg", "ros1msg": "msg", "ros2idl": "idl"}


@dataclass
class _Unit:
    """A chunk, or a run of top-level records (``compression is None``)."""

    pos: int
    end: int
    start_time: int = 0
    end_time: int = 0
    data_off: int = 0
    data_len: int = 0
    usize: int = 0
    crc: int = 0
    compression: str | None = None
    index_end: int = 0
    partial: bool = False
    has_index: bool = field(default=False)


@dataclass
class _Loaded:
    """A unit as read by the prefetch thread: its bytes (None if unusable, and why) and its index records."""

    unit: _Unit
    data: Buffer | None
    index: Buffer
    error: str | None = None
    unknown: bool = False


def _string(buf: bytes | memoryview, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    return bytes(buf[pos + 4 : pos + 4 + n]).decode("utf-8", "replace"), pos + 4 + n


#: Log times from here on do not fit the int64 nanoseconds of every table (MCAP stores them as u64).
_BEYOND_INT64 = 1 << 63

class McapSource(LogReader):
    """An MCAP file as batches of raw messages (see module doc). A selection skips the chunks whose message
    indexes list no selected message (by channel and log time); a chunk without a usable index is read."""

    format = "mcap"
    magic = MAGIC
    label = "an MCAP file"

    def __init__(
        self, path: Path, *, all_channels: bool = False, shown: Path | None = None, cleanup: Path | None = None
    ) -> None:
        super().__init__(path, shown=shown, cleanup=cleanup)
        self._all = all_channels
        self._schemas: dict[int, tuple[str, str, str]] = {}
        self._stats_start: int | None = None  # the statistics record's first message time
        self._all_known = False  # every channel is known: the summary lists them, or every chunk was walked
        self._pending_channels: dict[int, tuple[int, str, str]] = {}
        self._beyond_int64: dict[int, int] = {}  # per channel: messages logged at 2**63 ns or later (skipped)
        self._not_ros: set[int] = set()  # channels skipped for a non-ROS encoding (warned once each)
        self._undescribed: dict[int, int] = {}  # per channel id no usable channel record describes: messages
        self._map: FileView | None = None
        if self._size < 8 + 9:
            self._f.close()
            raise FormatError(
                "MCAP file holds nothing after its magic",
                path=path,
                fix="the recorder stopped before writing anything; record again",
            )
        self._units: list[_Unit] = []
        self.expected: dict[int, int] = {}
        self._scan()
        self.state.count_chunks(u.compression or "none" for u in self._units if u.compression is not None)
        self._map = FileView(self._f, self.path)

    # -- records -------------------------------------------------------------------------------------------
    def _schema(self, body: bytes | memoryview) -> None:
        try:
            (sid,) = struct.unpack_from("<H", body, 0)
            name, pos = _string(body, 2)
            enc, pos = _string(body, pos)
            (n,) = struct.unpack_from("<I", body, pos)
        except struct.error:
            self.state.warn("a schema record is damaged (its lengths overrun it); skipped it")
            return
        data = bytes(body[pos + 4 : pos + 4 + n]).decode("utf-8", "replace")
        self._schemas[sid] = (name, enc, data)
        for cid, (schema_id, topic, menc) in list(self._pending_channels.items()):
            if schema_id == sid:
                del self._pending_channels[cid]
                self._add_channel(cid, schema_id, topic, menc)

    def _channel(self, body: bytes | memoryview) -> None:
        try:
            cid, schema_id = struct.unpack_from("<HH", body, 0)
            topic, pos = _string(body, 4)
            menc, _ = _string(body, pos)
        except struct.error:
            self.state.warn("a channel record is damaged (its lengths overrun it); skipped it")
            return
        if cid in self._conns:
            return
        if schema_id and schema_id not in self._schemas:
            self._pending_channels[cid] = (schema_id, topic, menc)
            return
        self._add_channel(cid, schema_id, topic, menc)

    def _add_channel(self, cid: int, schema_id: int, topic: str, menc: str) -> None:
        name, senc, data = self._schemas.get(schema_id, ("", "", ""))
        if menc not in _ENCODINGS and not self._all:
            if menc not in _NON_ROS:
                raise FormatError(
                    f"topic {topic}: message encoding {menc!r} is not supported",
                    path=self.path,
                    fix="ladpipe reads ROS 2 CDR and ROS 1 messages; re-record with rmw cdr",
                )
            self.state.warn(
                f"topic {topic}: message encoding {menc!r} is not ROS (cdr or ros1); skipped",
                incomplete=False,
            )
            self._not_ros.add(cid)
            return
        fmt = _FORMATS.get(senc, "none")
        if fmt == "msg" and any(line.strip() == "---" for line in data.splitlines()):
            fmt = "srv"
        self._conns[cid] = Connection(
            cid,
            topic,
            name or "",
            _ENCODINGS.get(menc, "cdr"),  # type: ignore[arg-type]
            data,
            fmt,  # type: ignore[arg-type]
            menc,
        )

    def _read(self, pos: int, n: int) -> bytes:
        """``n`` bytes at ``pos``, buffered (the first pass reads many small records)."""
        self._f.seek(pos)
        return self._f.read(n)

    def _pread(self, pos: int, n: int) -> bytes:
        """``n`` bytes at ``pos`` (fewer at the end of the file); thread-safe."""
        assert self._map is not None
        return self._map.view(pos, n)

    # -- first pass ------------------------------------------------------------------------------------------
    def _scan(self) -> None:
        pos, size, ended = 8, self._size, False
        segment: _Unit | None = None
        while pos + 9 <= size:
            op, ln = _U8Q.unpack(self._read(pos, 9))
            end = pos + 9 + ln
            if op != OP_MESSAGE or (segment is not None and end - segment.pos > _SEGMENT_MAX):
                segment = None
            if end > size:
                self._cut(op, pos)
                self._summary(damaged=True)
                return
            if op == OP_CHUNK:
                self._chunk_unit(pos, end)
            elif op == OP_MSGINDEX and self._units and self._units[-1].compression is not None:
                self._units[-1].index_end = end
                self._units[-1].has_index = True
            elif op in (OP_SCHEMA, OP_CHANNEL):
                body = self._read(pos + 9, ln)
                (self._schema if op == OP_SCHEMA else self._channel)(body)
            elif op == OP_MESSAGE:
                if segment is None:
                    segment = _Unit(pos, end)
                    self._units.append(segment)
                segment.end = end
            elif op in (OP_DATAEND, OP_FOOTER):
                ended = True
                break
            pos = end
        if not ended:
            self.state.warn(
                f"log ends at byte {pos} of {size} without a DataEnd record (recorder stopped?); "
                "kept every complete message"
            )
        self._summary(damaged=not ended)

    def _cut(self, op: int, pos: int) -> None:
        what = {OP_CHUNK: "chunk", OP_MESSAGE: "message"}.get(op, f"record (opcode {op:#x})")
        if op == OP_CHUNK and pos + 9 + 40 <= self._size:
            self._chunk_unit(pos, self._size, partial=True)
        self.state.warn(
            f"log is cut off inside a {what} at byte {pos} of {self._size} (recorder stopped?); "
            "kept every complete message"
        )

    def _chunk_unit(self, pos: int, end: int, *, partial: bool = False) -> None:
        head = self._read(pos + 9, 32 + 256)
        start_time, end_time, usize, crc, clen = _CHUNK.unpack_from(head, 0)
        compression = head[32 : 32 + clen].decode("ascii", "replace")
        data_off = pos + 9 + 32 + clen + 8
        (data_len,) = struct.unpack_from("<Q", self._read(data_off - 8, 8), 0)
        if partial:
            data_len = max(0, min(data_len, self._size - data_off))
        self._units.append(
            _Unit(pos, end, start_time, end_time, data_off, data_len, usize, crc, compression, end, partial)
        )

    def _summary(self, *, damaged: bool = False) -> None:
        """Check the footer and magic; pick up schemas and channels repeated in the summary.

        The summary's chunk indexes find chunks the record walk did not reach (a damaged record before
        them: its length sends the walk past them, or its flipped opcode hides a chunk) and its statistics
        give every channel's message count, checked against what the chunks held (:meth:`batches`).
        After a walk that ended early (``damaged``), a missing footer says nothing new.
        """
        tail = self._read(self._size - 8 - 29, 37) if self._size >= 8 + 37 else b""
        if len(tail) != 37 or tail[-8:] != MAGIC or tail[0] != OP_FOOTER:
            if damaged:
                return
            self.state.warn(
                f"log has no footer after byte {self._size} (cut off in the summary); every "
                "message is present"
            )
            return
        summary_start = struct.unpack_from("<Q", tail, 9)[0]
        footer_pos = self._size - 8 - 29
        if not summary_start or summary_start >= footer_pos:
            return
        buf = self._read(summary_start, footer_pos - summary_start)
        pos = 0
        while pos + 9 <= len(buf):
            op, ln = _U8Q.unpack_from(buf, pos)
            if pos + 9 + ln > len(buf):
                break
            body = memoryview(buf)[pos + 9 : pos + 9 + ln]
            if op == OP_CHUNKINDEX and ln >= 32:
                self._listed_chunk(*struct.unpack_from("<QQ", body, 16))
            elif op == OP_STATISTICS and ln >= 46:
                count, first = struct.unpack_from("<Q", body, 0)[0], struct.unpack_from("<Q", body, 26)[0]
                self._stats_start = first if count and first < _BEYOND_INT64 else None
                (n,) = struct.unpack_from("<I", body, 42)
                pairs = bytes(body[46 : 46 + n - n % 10])
                self.expected = dict(struct.iter_unpack("<HQ", pairs))
            elif op == OP_SCHEMA:
                self._schema(memoryview(buf)[pos + 9 : pos + 9 + ln])
            elif op == OP_CHANNEL:
                self._channel(memoryview(buf)[pos + 9 : pos + 9 + ln])
                self._all_known = True
            pos += 9 + ln

    def _listed_chunk(self, pos: int, length: int) -> None:
        """A chunk the summary lists: added if the record walk missed it and a chunk record is there."""
        if any(u.pos == pos for u in self._units) or not 8 <= pos <= self._size - 9 - length:
            return
        if self._read(pos, 1) != bytes([OP_CHUNK]) or 9 + _U8Q.unpack(self._read(pos, 9))[1] != length:
            return
        self.state.warn(
            f"chunk at byte {pos} was not reached by the record walk (a record before it is damaged); "
            "read it where the summary lists it",
            incomplete=False,
        )
        self._chunk_unit(pos, pos + length)

    # -- messages --------------------------------------------------------------------------------------------
    def first_time(self) -> int | None:
        """The statistics' first message time, else the earliest chunk start or top-level message."""
        if self._stats_start is not None:
            return self._stats_start
        times = [u.start_time for u in self._units if u.compression is not None and not u.partial]
        for u in self._units:
            if u.compression is None and u.end - u.pos >= 9 + 14:
                times.append(struct.unpack_from("<Q", self._pread(u.pos + 9 + 6, 8), 0)[0])
        times = [t for t in times if t < _BEYOND_INT64]
        return min(times) if times else None

    def _skip(self, unit: _Unit, selection: Selection, found: npt.NDArray[np.int64]) -> bool:
        """Whether ``unit``'s message indexes show it holds no selected message (its messages then count
        as found for the statistics' check); a unit without a trustworthy index is never skipped."""
        if unit.compression is None or not unit.has_index or unit.partial:
            return False
        idx = self._pread(unit.end, unit.index_end - unit.end)
        counts: dict[int, int] = {}
        pos = 0
        while pos + 9 <= len(idx):
            op, ln = _U8Q.unpack_from(idx, pos)
            if op == OP_MSGINDEX:
                if ln < 6 or pos + 15 > len(idx):
                    return False
                cid, nbytes = struct.unpack_from("<HI", idx, pos + 9)
                if nbytes % 16 or 6 + nbytes > ln or pos + 15 + nbytes > len(idx) or cid not in self._conns:
                    return False  # damaged, or a channel not yet known: read the chunk
                times = np.frombuffer(idx, dtype="<u8", count=nbytes // 8, offset=pos + 15)[::2]
                if len(times) and selection.wants(self._conns[cid].topic) and (
                    selection.overlaps(int(times.min()), int(times.max()))
                ):
                    return False
                counts[cid] = counts.get(cid, 0) + len(times)
            pos += 9 + ln
        for cid, n in counts.items():
            found[cid] += n
        return True

    def _batches(self, selection: Selection) -> Iterator[Batch]:
        units = self._units
        if units and all(u.compression is not None for u in units):
            ordered = sorted(units, key=lambda u: (u.start_time, u.pos))
            if ordered != units:  # channels may live inside later chunks: learn them all first
                self._collect_channels()
            units = ordered
        found = np.zeros(1 << 16, dtype=np.int64)  # messages per channel id (u16)
        if not selection.everything:
            if not self._all_known:  # a skipped chunk may be the one defining a later chunk's channel
                self._collect_channels()
            units = [u for u in units if not self._skip(u, selection, found)]
        for loaded in prefetch(self._load, units):
            batch = self._unit_batch(loaded)
            del loaded
            if batch is not None:
                counts = np.bincount(batch.conn)
                found[: len(counts)] += counts
                yield batch.sort()
        self.state.warn_unplaced(self._undescribed, "channel id(s)", "no readable channel record describes")
        if self._beyond_int64:
            self.state.warn(
                f"{sum(self._beyond_int64.values())} message(s) have a log time of 2**63 ns or later (past the year "
                "2262, which no recorder's clock gives); skipped"
            )
            for cid, n in self._beyond_int64.items():  # counted: the statistics' check below is not about them
                found[cid] += n
        missing = sum(max(0, n - int(found[c])) for c, n in self.expected.items() if c in self._conns)
        if missing:
            self.state.warn(
                f"the log's statistics count {missing} more messages than its chunks hold; kept the "
                f"{int(found.sum())} there"
            )

    def _collect_channels(self) -> None:
        if self._all_known:
            return
        for loaded in prefetch(self._load, self._units):
            if loaded.data is not None:  # a bad chunk is reported by the pass that reads its messages
                self._walk(loaded.data, collect_only=True)
        self._all_known = True

    def _load(self, unit: _Unit) -> _Loaded:
        """Read and decompress one unit, check its CRC (on the prefetch thread: no state changes here)."""
        index = self._pread(unit.end, unit.index_end - unit.end) if unit.has_index else b""
        if unit.compression is None:
            return _Loaded(unit, self._pread(unit.pos, unit.end - unit.pos), index)
        raw = self._pread(unit.data_off, unit.data_len)
        try:
            if unit.partial:
                return _Loaded(unit, decompress_partial(raw, unit.compression), index)
            data = decompress(raw, unit.compression, unit.usize)
        except UnknownCompressionError:
            return _Loaded(unit, None, index, unknown=True)
        except Exception as err:
            return _Loaded(unit, None, index, f"does not decompress ({type(err).__name__})")
        if unit.crc and crc32(data) != unit.crc:
            return _Loaded(unit, None, index, "fails its CRC check")
        return _Loaded(unit, data, index)

    def _unit_data(self, loaded: _Loaded) -> Buffer | None:
        """The unit's bytes, or None (recorded as a skipped chunk) if they cannot be used."""
        unit = loaded.unit
        if loaded.unknown:
            raise FormatError(
                f"chunk at byte {unit.pos} uses unknown compression {unit.compression!r}",
                path=self.path,
                fix="recompress the log with zstd or lz4 (mcap recover)",
            )
        if loaded.error is not None:
            self._bad_chunk(unit, loaded.error)
        return loaded.data

    def _bad_chunk(self, unit: _Unit, why: str) -> None:
        self.state.skipped_chunks += 1
        self.state.warn(f"chunk at byte {unit.pos} {why}; skipped its messages")

    def _unit_batch(self, loaded: _Loaded) -> Batch | None:
        data = self._unit_data(loaded)
        if data is None:
            return None
        unit = loaded.unit
        read = (unit.index_end or unit.end) - unit.pos
        if unit.has_index and not unit.partial:
            batch = self._indexed(loaded.index, data)
            if batch is not None:
                batch.nbytes_read = read
                return batch
        batch = self._walk(data)
        batch.nbytes_read = read
        return batch

    def _indexed(self, idx: Buffer, data: Buffer) -> Batch | None:  # noqa: PLR0911  one exit per check of an untrusted index
        """Locate messages with the message indexes after the chunk; None if they cannot be trusted."""
        conns, times, offs = [], [], []
        pos = 0
        while pos + 9 <= len(idx):
            op, ln = _U8Q.unpack_from(idx, pos)
            if op == OP_MSGINDEX:
                cid, nbytes = struct.unpack_from("<HI", idx, pos + 9)
                if nbytes % 16 or 6 + nbytes > ln or pos + 15 + nbytes > len(idx):
                    return None  # a damaged index record: the chunk is walked instead
                pairs = np.frombuffer(idx, dtype="<i8", count=nbytes // 8, offset=pos + 15).reshape(-1, 2)
                if cid not in self._conns and len(pairs):
                    return None
                conns.append(np.full(len(pairs), cid, dtype=np.int64))
                times.append(pairs[:, 0])
                offs.append(pairs[:, 1])
            pos += 9 + ln
        buf = np.frombuffer(data, dtype=np.uint8)
        if not conns:
            if len(buf):
                return None
            empty = np.empty(0, np.int64)
            return Batch(buf, empty, empty, empty, empty)
        conn, time, off = np.concatenate(conns), np.concatenate(times), np.concatenate(offs)
        if len(off) and (int(off.min()) < 0 or int(off.max()) + 31 > len(buf)):
            return None
        if len(off) and not bool(np.all(buf[off] == OP_MESSAGE)):
            return None
        reclen = take_u64(buf, off + 1)
        start, length = off + 31, reclen - 22
        if len(off) and (int(length.min()) < 0 or int((start + length).max()) > len(buf)):
            return None
        if not tiles(off, reclen + 9, len(buf)):
            return None
        beyond = time < 0  # a u64 log time of 2**63 or later, read as int64
        if beyond.any():
            for cid, n in zip(*np.unique(conn[beyond], return_counts=True), strict=True):
                self._beyond_int64[int(cid)] = self._beyond_int64.get(int(cid), 0) + int(n)
            conn, time, start, length, off = (a[~beyond] for a in (conn, time, start, length, off))
        written = np.argsort(off, kind="stable")
        self.state.clock_steps.extend(clock_steps(conn[written], time[written]))
        order = np.lexsort((off, time))
        return Batch(buf, conn[order], time[order], start[order], length[order])

    def _walk(self, data: Buffer, *, collect_only: bool = False) -> Batch:
        """Walk the records of a decompressed chunk (or a run of top-level records)."""
        conn: list[int] = []
        time: list[int] = []
        start: list[int] = []
        length: list[int] = []
        pos, n = 0, len(data)
        unpack_head, unpack_msg = _U8Q.unpack_from, _MSG.unpack_from
        mv = memoryview(data)
        while pos + 9 <= n:
            op, ln = unpack_head(data, pos)
            body, end = pos + 9, pos + 9 + ln
            if end > n:
                break
            if op == OP_MESSAGE and not collect_only:
                cid, _seq, log_time = unpack_msg(data, body)
                if log_time >= _BEYOND_INT64:
                    self._beyond_int64[cid] = self._beyond_int64.get(cid, 0) + 1
                    pos = end
                    continue
                conn.append(cid)
                time.append(log_time)
                start.append(body + 22)
                length.append(ln - 22)
            elif op == OP_SCHEMA:
                self._schema(mv[body:end])
            elif op == OP_CHANNEL:
                self._channel(mv[body:end])
            pos = end
        known = self._conns
        keep = [i for i, c in enumerate(conn) if c in known]
        for c in conn:
            if c not in known and c not in self._not_ros:
                self._undescribed[c] = self._undescribed.get(c, 0) + 1
        if len(keep) != len(conn):
            conn, time = [conn[i] for i in keep], [time[i] for i in keep]
            start, length = [start[i] for i in keep], [length[i] for i in keep]
        batch = Batch(
            np.frombuffer(data, dtype=np.uint8),
            np.array(conn, dtype=np.int64),
            np.array(time, dtype=np.int64),
            np.array(start, dtype=np.int64),
            np.array(length, dtype=np.int64),
        )
        self.state.clock_steps.extend(clock_steps(batch.conn, batch.time))  # records walk in written order
        return batch
