"""Decompression and byte gathering shared by the MCAP and ROS 1 readers."""

from __future__ import annotations

import bz2
import queue
import threading
from collections import deque
from collections.abc import Callable, Generator, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TypeVar

import lz4.frame
import numpy as np
import numpy.typing as npt
import zstandard
from numpy.lib.stride_tricks import sliding_window_view

try:  # ISA-L's CRC-32 (carry-less multiply): 11.5 GB/s here against zlib's 1.7 (200 MB, best of 3)
    from isal.isal_zlib import crc32
except ImportError:  # pragma: no cover - the pipeline extra installs isal
    from zlib import crc32

__all__ = [
    "Buffer",
    "background",
    "crc32",
    "decompress",
    "decompress_partial",
    "gather",
    "prefetch",
    "rows",
    "take_u32",
    "take_u64",
    "tiles",
]

Buffer = bytes | memoryview
"""Bytes of a file or chunk: as read from the file, or a decompressed copy."""
T = TypeVar("T")
R = TypeVar("R")


class UnknownCompressionError(Exception):
    """A chunk compression this reader does not know."""


def prefetch(fn: Callable[[T], R], items: Iterable[T], depth: int = 2) -> Iterator[R]:
    """``map(fn, items)`` with up to ``depth`` calls running ahead on one background thread.

    For reading and decompressing chunks (file reads, zstd, lz4, bz2 and crc32 release the GIL) while the
    caller decodes the previous one. Results come in order; an error is raised where its result would be.
    """
    pool = ThreadPoolExecutor(1, thread_name_prefix="ladpipe-read")
    pending: deque[Future[R]] = deque()
    source = iter(items)
    try:
        for item in source:
            pending.append(pool.submit(fn, item))
            if len(pending) > depth:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


_END = object()


def background(items: Iterator[T], depth: int = 2) -> Generator[T, None, None]:
    """The items of a generator, produced on a background thread up to ``depth`` ahead, in order.

    For sources whose reading releases the GIL in parts (sqlite3 steps through its pages without it).
    An error in the generator is raised here, after the items before it. Closing this iterator early
    stops the generator at its next item.
    """
    out: queue.Queue[object] = queue.Queue(depth)
    stop = threading.Event()

    def put(item: object) -> bool:
        while not stop.is_set():
            try:
                out.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def run() -> None:
        try:
            for item in items:
                if not put(item):
                    return
        except BaseException as err:  # handed to the consumer, raised there
            put(_Raised(err))
            return
        put(_END)

    thread = threading.Thread(target=run, name="ladpipe-fetch", daemon=True)
    thread.start()
    try:
        while (item := out.get()) is not _END:
            if isinstance(item, _Raised):
                raise item.err
            yield item  # type: ignore[misc]
    finally:
        stop.set()
        thread.join()


class _Raised:
    def __init__(self, err: BaseException) -> None:
        self.err = err


def decompress(data: Buffer, compression: str, size: int) -> Buffer:
    """Decompress a whole chunk (``size`` is the uncompressed size, 0 if unknown); uncompressed: as is."""
    if compression in ("", "none"):
        return data
    if compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        return bytes(lz4.frame.decompress(data))
    if compression == "bz2":
        return bz2.decompress(data)
    raise UnknownCompressionError(compression)


def decompress_partial(data: Buffer, compression: str) -> Buffer:
    """Decompress as much of a cut-off chunk as possible."""
    try:
        if compression in ("", "none"):
            return data
        if compression == "zstd":
            return bytes(zstandard.ZstdDecompressor().decompressobj().decompress(data))
        if compression == "lz4":
            return bytes(lz4.frame.LZ4FrameDecompressor().decompress(data))
        if compression == "bz2":
            return bytes(bz2.BZ2Decompressor().decompress(data))
    except (zstandard.ZstdError, RuntimeError, OSError, EOFError, ValueError):
        return b""
    raise UnknownCompressionError(compression)


def rows(buf: npt.NDArray[np.uint8], start: npt.NDArray[np.int64], size: int) -> npt.NDArray[np.uint8]:
    """The ``(len(start), size)`` matrix of ``buf[s:s + size]`` for each start (one row copy each)."""
    if size == 0 or len(start) == 0:
        return np.zeros((len(start), size), dtype=np.uint8)
    if buf.flags.c_contiguous and len(buf) >= size:
        # One ``size``-byte item starting at every byte: taking items copies each row in one piece (a
        # sliding window of bytes copies byte by byte: 144,000 benchmark scans 21 ms -> 18 ms, 20,000
        # Twists 0.19 -> 0.12 ms).
        items = np.ndarray((len(buf) - size + 1,), np.dtype(f"V{size}"), buffer=buf, strides=(1,))
        out: npt.NDArray[np.uint8] = items[start].view(np.uint8).reshape(len(start), size)
        return out
    windows = sliding_window_view(buf, size)
    return windows[start]


def take_u32(buf: npt.NDArray[np.uint8], pos: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """Little-endian uint32 at each position of ``buf``."""
    return rows(buf, pos, 4).view("<u4").reshape(len(pos)).astype(np.int64)


def take_u64(buf: npt.NDArray[np.uint8], pos: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """Little-endian uint64 (as int64) at each position of ``buf``."""
    return rows(buf, pos, 8).view("<i8").reshape(len(pos))


def gather(
    buf: npt.NDArray[np.uint8], start: npt.NDArray[np.int64], length: npt.NDArray[np.int64]
) -> npt.NDArray[np.uint8]:
    """The messages ``buf[start[i]:start[i] + length[i]]`` concatenated into one contiguous array."""
    n = len(start)
    if n == 0:
        return np.empty(0, dtype=np.uint8)
    first = int(length[0])
    if bool(np.all(length == first)):
        return rows(buf, start, first).reshape(-1)
    mv = memoryview(buf.data)
    joined = b"".join([mv[s : s + n_] for s, n_ in zip(start.tolist(), length.tolist(), strict=True)])
    return np.frombuffer(joined, dtype=np.uint8)


def tiles(off: npt.NDArray[np.int64], size: npt.NDArray[np.int64], n: int) -> bool:
    """Whether records of ``size`` bytes at ``off`` cover ``0:n`` exactly, each byte once.

    Only then does an index list every record of its chunk: an index record lost (a log cut inside the
    index records after a chunk) or a chunk that also holds schema or channel records fails this, and the
    chunk's records are walked instead, so no message goes missing with its index.
    """
    if len(off) == 0:
        return n == 0
    order = np.argsort(off, kind="stable")
    o, s = off[order], size[order]
    return int(o[0]) == 0 and int(o[-1] + s[-1]) == n and bool(np.all(o[1:] == o[:-1] + s[:-1]))
