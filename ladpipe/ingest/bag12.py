"""ROS bag format 1.2 (``#ROSRECORD V1.2``, ROS Box Turtle, 2009-2010): flat records, no chunks.

Every record is ``<header length><header fields><data length><data>``, as in format 2.0, but there are no
connections or chunks: a message-definition record (op 1: topic, md5, type, def) comes before the first
message of its topic, and each message record (op 2) names its topic, md5 and type and carries its receipt
time (sec, nsec). The file header (op 3) points to the index (op 4 records) at the end, which is not needed
here: the records are walked in file order, in segments, each one batch of messages. rosbags refuses these
files ("File magic is invalid"); the ROS 1 serialisation of the messages is the one format 2.0 uses.

A file cut off by a recorder that stopped keeps every complete message and is marked incomplete, as the
other readers do.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ladpipe.errors import FormatError
from ladpipe.ingest.bagfile import parse_header, records
from ladpipe.ingest.fileview import FileView
from ladpipe.ingest.model import Batch, Connection, LogReader, Selection

__all__ = ["MAGIC", "LegacyBagSource"]

MAGIC = b"#ROSRECORD V1.2\n"
OP_DEF, OP_MSG, OP_FILEHEADER, OP_INDEX = 0x01, 0x02, 0x03, 0x04
SEGMENT = 4 << 20  # bytes of records per batch
_U32 = struct.Struct("<I")


class LegacyBagSource(LogReader):
    """A format 1.2 bag as batches of raw messages (see module doc). It has no chunks to skip: a selection
    is applied to the records walked."""

    format = "bag-v1.2"
    magic = MAGIC
    label = "a ROS bag format 1.2"

    def __init__(self, path: Path, *, shown: Path | None = None, cleanup: Path | None = None) -> None:
        super().__init__(path, shown=shown, cleanup=cleanup)
        self._ids: dict[tuple[str, str], int] = {}
        self._map = FileView(self._f, self.path)
        self._start, self._index_pos = self._file_header()

    def _file_header(self) -> tuple[int, int]:
        """Where the records after the file header start, and the index position (0: none)."""
        head = self._map.view(len(MAGIC), 4)
        hl = _U32.unpack_from(head, 0)[0] if len(head) == 4 else -1
        view = self._map.view(len(MAGIC), 8 + hl) if hl >= 0 else b""
        fields = parse_header(view[4 : 4 + hl]) if hl >= 0 and 8 + hl <= len(view) else {}
        if fields.get("op") != bytes([OP_FILEHEADER]):
            self.close()
            raise FormatError(
                "ROS bag format 1.2 without a file header record",
                path=self.path,
                fix="the file is damaged or holds nothing; record again",
            )
        dl = _U32.unpack_from(view, 4 + hl)[0]
        index_pos = struct.unpack("<Q", fields.get("index_pos", b"").ljust(8, b"\0")[:8])[0]
        return len(MAGIC) + 8 + hl + dl, index_pos if 0 < index_pos <= self._size else 0

    def _conn(self, fields: dict[str, bytes], definition: str) -> int:
        """The connection id of a (topic, md5) pair, created at its first record."""
        topic = fields.get("topic", b"").decode("utf-8", "replace")
        key = (topic, fields.get("md5", b"").decode("ascii", "replace"))
        cid = self._ids.get(key)
        if cid is None:
            cid = self._ids[key] = len(self._ids)
            msgtype = fields.get("type", b"").decode("utf-8", "replace")
            self._conns[cid] = Connection(cid, topic, msgtype, "ros1", definition, "msg" if definition else "none")
        return cid

    def first_time(self) -> int | None:
        """The first message's time in the first segment of records."""
        times = self._segment(self._start)[0].time
        return int(times.min()) if len(times) else None

    def _batches(self, selection: Selection) -> Iterator[Batch]:
        pos, size = self._start, self._size
        while pos < size:
            batch, end, cut = self._segment(pos)
            if cut is not None:
                self.state.warn(
                    f"bag is cut off inside a record at byte {cut} of {size} (recorder stopped?); "
                    "kept every complete message"
                )
            if len(batch):
                yield batch.sort()
            if cut is not None or end <= pos:
                return
            pos = end
            if self._index_pos and pos >= self._index_pos:
                return
        if not self._index_pos:
            self.state.warn("bag has no index (its recorder did not close it); kept every complete message")

    def _segment(self, pos: int) -> tuple[Batch, int, int | None]:
        """The messages of the records from ``pos`` on, about :data:`SEGMENT` bytes of them.

        Returns the batch (offsets relative to the segment's buffer), where the next segment starts, and
        the byte where the file is cut off (None if it is not).
        """
        window = 2 * SEGMENT
        while True:  # a window of the file; grown while one record does not fit in it
            seg = self._map.view(pos, window)
            batch, at, exhausted = self._walk(seg, pos)
            if not exhausted or at or pos + len(seg) >= self._size:
                break
            window *= 2
        cut = pos + at if exhausted and at < len(seg) and pos + len(seg) >= self._size else None
        batch.nbytes_read = at
        return batch, pos + at, cut

    def _walk(self, seg: bytes, pos: int) -> tuple[Batch, int, bool]:
        """The messages of ``seg`` (read at ``pos``), where its complete records end, and whether the
        walk ran out of complete records (rather than stopping at the segment size or the index)."""
        conn: list[int] = []
        time: list[int] = []
        start: list[int] = []
        length: list[int] = []
        at, exhausted = 0, False
        limit = (self._index_pos - pos) if self._index_pos > pos else len(seg)
        for fields, body, dl in records(seg):
            op = fields.get("op", b"\0")[0]
            if op == OP_INDEX:
                break
            if op == OP_MSG:
                conn.append(self._conn(fields, ""))
                time.append(_time(fields))
                start.append(body)
                length.append(dl)
            elif op == OP_DEF:
                self._conn(fields, fields.get("def", b"").decode("utf-8", "replace"))
            at = body + dl
            if at >= limit or at >= SEGMENT:
                break
        else:  # walked past the last complete record: anything left is a record cut short
            exhausted = True
        batch = Batch(
            np.frombuffer(seg, dtype=np.uint8),
            np.array(conn, dtype=np.int64),
            np.array(time, dtype=np.int64),
            np.array(start, dtype=np.int64),
            np.array(length, dtype=np.int64),
        )
        return batch, at, exhausted


def _time(fields: dict[str, bytes]) -> int:
    sec = _U32.unpack(fields.get("sec", b"\0\0\0\0")[:4].ljust(4, b"\0"))[0]
    nsec = _U32.unpack(fields.get("nsec", b"\0\0\0\0")[:4].ljust(4, b"\0"))[0]
    return int(sec) * 1_000_000_000 + int(nsec)
