"""One topic's Parquet file, streamed: raw messages accumulate, decode in batches, write as row groups."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.parquet as pq

from ladpipe.ingest.bulk import Segment
from ladpipe.ingest.chunks import gather
from ladpipe.ingest.decode import DecodeFailureError, TopicDecoder

__all__ = ["ROW_GROUP_BYTES", "ROW_GROUP_ROWS", "TopicWriter", "WriteQueue", "write_options"]

ROW_GROUP_ROWS = 65_536
ROW_GROUP_BYTES = 8 << 20
PIN_SHARE = 4  # keep a batch buffer alive for a topic holding at least 1/PIN_SHARE of it ...
PIN_BYTES = 32 << 20  # ... and flush once the buffers a topic keeps alive reach this
COMPRESSION = "snappy"
ARRAY_COMPRESSION = "none"


def _leaves(prefix: str, t: pa.DataType, in_list: bool = False) -> Iterator[tuple[str, pa.DataType, bool]]:
    """``(parquet column path, type, inside a list)`` of every leaf column under one field."""
    if pa.types.is_struct(t):
        for f in t:
            yield from _leaves(f"{prefix}.{f.name}", f.type, in_list)
    elif pa.types.is_list(t):
        yield from _leaves(f"{prefix}.list.element", t.value_type, True)
    else:
        yield prefix, t, in_list


def compression(schema: pa.Schema, arrays: str = ARRAY_COMPRESSION) -> str | dict[str, str]:
    """Per-column codecs: snappy, except ``arrays`` for float32 arrays (LaserScan ranges and intensities).

    Uncompressed float32 arrays write about 30% faster (whole-process CPU on a 60-minute log: -0.8 s of 3.9 s)
    for files 8% (noise-like ranges) to 66% (simulated scans) larger; every reader handles either.
    """
    if arrays == COMPRESSION:
        return COMPRESSION
    return {
        path: arrays if in_list and t == pa.float32() else COMPRESSION
        for f in schema
        for path, t, in_list in _leaves(f.name, f.type)
    }


def write_options(schema: pa.Schema) -> dict[str, object]:
    """ParquetWriter options: snappy (fast on float arrays), dictionaries for top-level strings only.

    The file's key-value metadata is written once, at close (``store_schema`` off, so readers see exactly
    the provenance keys, and the source hash computed alongside can join them).
    """
    strings = [f.name for f in schema if pa.types.is_string(f.type)]
    return {
        "compression": compression(schema),
        "use_dictionary": strings,
        "write_statistics": ["log_time_ns", "stamp_ns"],
        "store_schema": False,
    }


class WriteQueue:
    """One background thread that writes row groups (pyarrow releases the GIL) while decoding goes on.

    Jobs run in submission order, so every file's row groups keep their order; at most ``depth`` tables
    wait at a time, so memory stays flat.
    """

    def __init__(self, depth: int = 2) -> None:
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="ladpipe-parquet")
        self._pending: deque[Future[None]] = deque()
        self._depth = depth

    def submit(self, fn: Callable[..., None], *args: Any) -> None:
        """Queue ``fn(*args)``; block while ``depth`` jobs are already waiting."""
        while len(self._pending) >= self._depth:
            self._pending.popleft().result()
        self._pending.append(self._pool.submit(fn, *args))

    def drain(self) -> None:
        """Wait for every queued job (re-raising its error)."""
        while self._pending:
            self._pending.popleft().result()

    def close(self) -> None:
        """Drain and stop the thread."""
        try:
            self.drain()
        finally:
            self._pool.shutdown(wait=True, cancel_futures=True)


@dataclass
class TopicSummary:
    """What ingest.json records about one written topic."""

    count: int
    first_ns: int
    last_ns: int


class TopicWriter:
    """Accumulates one topic's raw messages and writes them as Parquet row groups in log-time order.

    Messages that make up a good part of their batch's buffer (LaserScans in an MCAP chunk) stay where they
    are, the buffer kept alive, and their fields are gathered straight into the columns; others are first
    copied out so the buffer can go. Either way memory stays bounded by the row-group limits.
    """

    def __init__(
        self, path: Path, decoder: TopicDecoder, metadata: dict[str, str], topic: str, queue: WriteQueue
    ) -> None:
        self.path, self.decoder, self.metadata, self.topic = path, decoder, metadata, topic
        self.queue = queue
        self._buf: list[npt.NDArray[np.uint8]] = []
        self._start: list[npt.NDArray[np.int64]] = []
        self._len: list[npt.NDArray[np.int64]] = []
        self._time: list[npt.NDArray[np.int64]] = []
        self._rows = self._bytes = self._pinned = 0
        self._writer: pq.ParquetWriter | None = None
        self._written = 0
        self._last = -(2**63)
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self.count = 0
        self.unsorted = False
        self.failure: str | None = None

    def add(
        self,
        buf: npt.NDArray[np.uint8],
        start: npt.NDArray[np.int64],
        length: npt.NDArray[np.int64],
        time: npt.NDArray[np.int64],
    ) -> None:
        """Queue messages ``buf[start[i]:start[i] + length[i]]``; flush a row group when enough gathered."""
        n = len(length)
        if n == 0:
            return
        nbytes = int(length.sum())
        if nbytes * PIN_SHARE >= len(buf) and int(length.min()) == int(length.max()):
            self._pinned += len(buf)
        else:
            buf = gather(buf, start, length)
            start = np.zeros(n, dtype=np.int64)
            np.cumsum(length[:-1], out=start[1:])
        self._buf.append(buf)
        self._start.append(start)
        self._len.append(length)
        self._time.append(time)
        self._rows += n
        self._bytes += nbytes
        self.count += n
        if self._rows >= ROW_GROUP_ROWS or self._bytes >= ROW_GROUP_BYTES or self._pinned >= PIN_BYTES:
            self.flush()

    def flush(self) -> None:
        """Decode and write what is queued as one row group."""
        if not self._rows:
            return
        bufs, starts, lengths = self._buf, self._start, self._len
        time = self._time[0] if len(self._time) == 1 else np.concatenate(self._time)
        self._buf, self._start, self._len, self._time = [], [], [], []
        self._rows = self._bytes = self._pinned = 0
        in_order = len(time) < 2 or bool(np.all(time[1:] >= time[:-1]))
        if int(time[0]) < self._last or not in_order:
            self.unsorted = self.unsorted or int(time.min()) < self._last
        size = _uniform_size(lengths)
        if in_order and size:
            table = self._decode_rows(list(zip(bufs, starts, strict=True)), size, time)
        else:
            datas = [gather(b, st, ln) for b, st, ln in zip(bufs, starts, lengths, strict=True)]
            data = datas[0] if len(datas) == 1 else np.concatenate(datas)
            length = lengths[0] if len(lengths) == 1 else np.concatenate(lengths)
            if not in_order:
                data, length, time = _sorted(data, length, time)
            table = self._decode(data, length, time)
        self._last = max(self._last, int(time[-1]))
        self.first_ns = int(time[0]) if self.first_ns is None else min(self.first_ns, int(time[0]))
        self.last_ns = int(time[-1]) if self.last_ns is None else max(self.last_ns, int(time[-1]))
        if self._writer is None:
            self._writer = pq.ParquetWriter(self.path, table.schema, **write_options(table.schema))
        self.queue.submit(self._writer.write_table, table, len(table) + 1)
        self._written += len(table)

    def _decode_rows(self, segs: list[Segment], size: int, time: npt.NDArray[np.int64]) -> pa.Table:
        try:
            return self.decoder.decode_rows(segs, size, time)
        except DecodeFailureError as err:
            if self._written:
                raise
            self.failure = str(err)
            self.decoder.to_raw()
            return self.decoder.decode_rows(segs, size, time)

    def _decode(
        self, data: npt.NDArray[np.uint8], length: npt.NDArray[np.int64], time: npt.NDArray[np.int64]
    ) -> pa.Table:
        try:
            return self.decoder.decode(data, length, time)
        except DecodeFailureError as err:
            if self._written:
                raise
            self.failure = str(err)
            self.decoder.to_raw()
            return self.decoder.decode(data, length, time)

    def close(self, extra: dict[str, str]) -> None:
        """Flush, finish the file (empty with its schema if no message came) with its metadata, sort."""
        self.flush()
        self.metadata.update(extra)
        if self._writer is None:
            self._writer = pq.ParquetWriter(
                self.path, self.decoder.schema, **write_options(self.decoder.schema)
            )
        self.queue.drain()
        self._writer.add_key_value_metadata(self.metadata)
        self._writer.close()
        if self.unsorted:
            table = pq.read_table(self.path)
            table = table.take(pa.array(np.argsort(table["log_time_ns"].to_numpy(), kind="stable")))
            with pq.ParquetWriter(self.path, table.schema, **write_options(table.schema)) as w:
                w.write_table(table, row_group_size=ROW_GROUP_ROWS)
                w.add_key_value_metadata(self.metadata)


def _uniform_size(lengths: list[npt.NDArray[np.int64]]) -> int:
    """The one message size of every queued batch, or 0 if sizes differ (or are 0)."""
    size = int(lengths[0][0])
    for length in lengths:
        if int(length.min()) != size or int(length.max()) != size:
            return 0
    return size


def _sorted(
    data: npt.NDArray[np.uint8], length: npt.NDArray[np.int64], time: npt.NDArray[np.int64]
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """The queued messages reordered by log time (stable)."""
    order = np.argsort(time, kind="stable")
    offsets = np.zeros(len(length) + 1, dtype=np.int64)
    np.cumsum(length, out=offsets[1:])
    return gather(data, offsets[:-1][order], length[order]), length[order], time[order]
