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

from ladpipe.errors import FormatError
from ladpipe.ingest.chunks import gather
from ladpipe.ingest.decode import DecodeFailureError, TopicDecoder

__all__ = ["ROW_GROUP_BYTES", "ROW_GROUP_ROWS", "TopicWriter", "WriteQueue", "float_arrays", "write_options"]

ROW_GROUP_ROWS = 65_536
ROW_GROUP_BYTES = 8 << 20
JOIN_BYTES = 256 << 10  # at a flush, gathered batches smaller than this are joined into one matrix
COMPRESSION = "snappy"
ARRAY_COMPRESSION = "snappy"  # float arrays are also BYTE_STREAM_SPLIT: smaller and faster, see compression()
WRITE_LANES = 2  # Parquet writer threads (pyarrow encodes without the GIL): one file is always on one lane


def _leaves(prefix: str, t: pa.DataType, in_list: bool = False) -> Iterator[tuple[str, pa.DataType, bool]]:
    """``(parquet column path, type, inside a list)`` of every leaf column under one field."""
    if pa.types.is_struct(t):
        for f in t:
            yield from _leaves(f"{prefix}.{f.name}", f.type, in_list)
    elif pa.types.is_list(t):
        yield from _leaves(f"{prefix}.list.element", t.value_type, True)
    else:
        yield prefix, t, in_list


def float_arrays(schema: pa.Schema) -> list[str]:
    """Parquet paths of the float leaves inside lists (LaserScan ranges and intensities, covariances)."""
    return [
        path
        for f in schema
        for path, t, in_list in _leaves(f.name, f.type)
        if in_list and pa.types.is_floating(t) and t.bit_width in (32, 64)
    ]


def compression(schema: pa.Schema, arrays: str = ARRAY_COMPRESSION) -> str | dict[str, str]:
    """Per-column codecs: snappy, except ``arrays`` for float arrays (:func:`float_arrays`).

    Float arrays are also written BYTE_STREAM_SPLIT (see :func:`write_options`): their exponent bytes then
    compress, and snappy has less to do: split + snappy encodes scans in about 0.7x the CPU of plain snappy,
    10 % smaller (``benchmarks/results/ingest_encoding.md``). Snappy is kept for the readers that lack LZ4_RAW.
    """
    arrays_at = float_arrays(schema)
    if arrays == COMPRESSION or not arrays_at:  # the default: one codec for every column
        return COMPRESSION
    codecs = {path: COMPRESSION for f in schema for path, _t, _l in _leaves(f.name, f.type)}
    codecs.update(dict.fromkeys(arrays_at, arrays))
    return codecs


def write_options(schema: pa.Schema) -> dict[str, object]:
    """ParquetWriter options: :func:`compression`, float arrays split, dictionaries for top-level strings.

    The file's key-value metadata is written once, at close (``store_schema`` off, so readers see exactly
    the provenance keys, and the source hash computed alongside can join them).
    """
    strings = [f.name for f in schema if pa.types.is_string(f.type)]
    return {
        "compression": compression(schema),
        "use_dictionary": strings,
        "use_byte_stream_split": float_arrays(schema),
        "write_statistics": ["log_time_ns", "stamp_ns"],
        "store_schema": False,
    }


class WriteQueue:
    """Background threads that write row groups (pyarrow encodes without the GIL) while decoding goes on.

    Each file is bound to one lane (a single thread) at its first job, the lane with the fewest bytes
    queued so far, so a file's row groups keep their order and its bytes never depend on thread timing;
    two heavy topics (the scanners) encode side by side. A lane holds at most ``depth`` jobs, the one
    being written included, so memory stays flat. Two, not one: decoding the next row group of a topic
    goes on while its last one is encoded, instead of the main thread (and behind it the reading) waiting
    for the encoder (the figures, and what the second slot costs in memory: ``benchmarks/results/ingest_encoding.md``).
    """

    def __init__(self, depth: int = 2, lanes: int | None = None) -> None:
        lanes = lanes or WRITE_LANES
        self._pools = [ThreadPoolExecutor(1, thread_name_prefix=f"ladpipe-parquet{k}") for k in range(lanes)]
        self._pending: list[deque[Future[None]]] = [deque() for _ in range(lanes)]
        self._load = [0] * lanes
        self._lane: dict[object, int] = {}
        self._depth = depth

    def submit(self, key: object, nbytes: int, fn: Callable[..., None], *args: Any) -> None:
        """Queue ``fn(*args)`` on ``key``'s lane; block while it holds ``depth`` jobs."""
        lane = self._lane.get(key)
        if lane is None:
            lane = self._lane[key] = self._load.index(min(self._load))
        self._load[lane] += nbytes
        pending = self._pending[lane]
        while len(pending) >= self._depth:
            pending.popleft().result()
        pending.append(self._pools[lane].submit(fn, *args))

    def drain(self) -> None:
        """Wait for every queued job (re-raising the first error)."""
        for pending in self._pending:
            while pending:
                pending.popleft().result()

    def close(self) -> None:
        """Drain and stop the threads."""
        try:
            self.drain()
        finally:
            for pool in self._pools:
                pool.shutdown(wait=True, cancel_futures=True)


@dataclass
class TopicSummary:
    """What ingest.json records about one written topic."""

    count: int
    first_ns: int
    last_ns: int


class TopicWriter:
    """Accumulates one topic's raw messages and writes them as Parquet row groups in log-time order.

    Each batch's messages are copied out of its buffer (one gather); at a flush, messages of one size are
    decoded column by column straight from those copies (small ones joined first).
    """

    def __init__(
        self, path: Path, decoder: TopicDecoder, metadata: dict[str, str], topic: str, queue: WriteQueue
    ) -> None:
        self.path, self.decoder, self.metadata, self.topic = path, decoder, metadata, topic
        self.queue = queue
        self._data: list[npt.NDArray[np.uint8]] = []
        self._len: list[npt.NDArray[np.int64]] = []
        self._time: list[npt.NDArray[np.int64]] = []
        self._rows = self._bytes = 0
        self._writer: pq.ParquetWriter | None = None
        self._decoded = 0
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
        if not len(length):
            return
        data = gather(buf, start, length)
        self._data.append(data)
        self._len.append(length)
        self._time.append(time)
        self._rows += len(length)
        self._bytes += len(data)
        self.count += len(length)
        if self._rows >= ROW_GROUP_ROWS or self._bytes >= ROW_GROUP_BYTES:
            self.flush()

    def flush(self) -> None:
        """Decode and write what is queued as one row group."""
        if not self._rows:
            return
        datas, lengths = self._data, self._len
        time = self._time[0] if len(self._time) == 1 else np.concatenate(self._time)
        self._data, self._len, self._time, self._rows, self._bytes = [], [], [], 0, 0
        in_order = len(time) < 2 or bool(np.all(time[1:] >= time[:-1]))
        size = _uniform_size(lengths)
        if in_order and size:
            table = self._decode_rows(_segments(datas, size), time)
        else:
            data = datas[0] if len(datas) == 1 else np.concatenate(datas)
            length = lengths[0] if len(lengths) == 1 else np.concatenate(lengths)
            if not in_order:
                data, length, time = _sorted(data, length, time)
            table = self._decode(data, length, time)
        if len(table) != len(time):  # messages that did not decode were dropped (counted by the decoder)
            self.count -= len(time) - len(table)
            time = table["log_time_ns"].to_numpy()
            if not len(time):
                return
        if int(time[0]) < self._last:
            self.unsorted = True
        self._last = max(self._last, int(time[-1]))
        self.first_ns = int(time[0]) if self.first_ns is None else min(self.first_ns, int(time[0]))
        self.last_ns = int(time[-1]) if self.last_ns is None else max(self.last_ns, int(time[-1]))
        if self._writer is None:
            self._writer = pq.ParquetWriter(self.path, table.schema, **write_options(table.schema))
        self.queue.submit(self, table.nbytes, self._writer.write_table, table, len(table) + 1)

    def _decode_rows(self, segs: list[npt.NDArray[np.uint8]], time: npt.NDArray[np.int64]) -> pa.Table:
        try:
            table = self.decoder.decode_rows(segs, time)
        except DecodeFailureError as err:
            self._failed(err)
            table = self.decoder.decode_rows(segs, time)
        self._decoded += len(table)
        return table

    def _decode(
        self, data: npt.NDArray[np.uint8], length: npt.NDArray[np.int64], time: npt.NDArray[np.int64]
    ) -> pa.Table:
        try:
            table = self.decoder.decode(data, length, time)
        except DecodeFailureError as err:
            self._failed(err)
            table = self.decoder.decode(data, length, time)
        self._decoded += len(table)
        return table

    def _failed(self, err: DecodeFailureError) -> None:
        """The definition does not fit: keep raw bytes if nothing was decoded yet, else stop cleanly."""
        if self._decoded:
            raise FormatError(
                f"topic {self.topic}: a message after the first {self._decoded} does not match its "
                f"definition ({err})",
                path=self.metadata.get("source_path"),
                fix="the log mixes message versions on one topic; record them on separate topics",
            ) from err
        self.failure = str(err)
        self.decoder.to_raw()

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


def _segments(datas: list[npt.NDArray[np.uint8]], size: int) -> list[npt.NDArray[np.uint8]]:
    """The gathered batches as ``(n, size)`` matrices; runs of small ones joined (fewer, larger copies)."""
    segs: list[npt.NDArray[np.uint8]] = []
    run: list[npt.NDArray[np.uint8]] = []
    for data in datas:
        if len(data) < JOIN_BYTES:
            run.append(data)
            continue
        if run:
            segs.append(np.concatenate(run).reshape(-1, size))
            run = []
        segs.append(data.reshape(-1, size))
    if run:
        segs.append((run[0] if len(run) == 1 else np.concatenate(run)).reshape(-1, size))
    return segs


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
