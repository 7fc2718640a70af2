"""Decompression and byte gathering shared by the MCAP and ROS 1 readers."""

from __future__ import annotations

import bz2

import lz4.frame
import numpy as np
import numpy.typing as npt
import zstandard

__all__ = ["decompress", "decompress_partial", "gather", "take_u32", "take_u64"]


class UnknownCompressionError(Exception):
    """A chunk compression this reader does not know."""


def decompress(data: bytes | memoryview, compression: str, size: int) -> bytes:
    """Decompress a whole chunk (``size`` is the uncompressed size, 0 if unknown)."""
    if compression in ("", "none"):
        return bytes(data)
    if compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        return bytes(lz4.frame.decompress(data))
    if compression == "bz2":
        return bz2.decompress(data)
    raise UnknownCompressionError(compression)


def decompress_partial(data: bytes | memoryview, compression: str) -> bytes:
    """Decompress as much of a cut-off chunk as possible."""
    try:
        if compression in ("", "none"):
            return bytes(data)
        if compression == "zstd":
            return bytes(zstandard.ZstdDecompressor().decompressobj().decompress(data))
        if compression == "lz4":
            return bytes(lz4.frame.LZ4FrameDecompressor().decompress(data))
        if compression == "bz2":
            return bytes(bz2.BZ2Decompressor().decompress(data))
    except (zstandard.ZstdError, RuntimeError, OSError, EOFError, ValueError):
        return b""
    raise UnknownCompressionError(compression)


def take_u32(buf: npt.NDArray[np.uint8], pos: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """Little-endian uint32 at each position of ``buf``."""
    b = buf[pos[:, None] + np.arange(4)].astype(np.int64)
    out: npt.NDArray[np.int64] = b[:, 0] | (b[:, 1] << 8) | (b[:, 2] << 16) | (b[:, 3] << 24)
    return out


def take_u64(buf: npt.NDArray[np.uint8], pos: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """Little-endian uint64 (as int64) at each position of ``buf``."""
    return np.ascontiguousarray(buf[pos[:, None] + np.arange(8)]).view("<i8").reshape(len(pos))


def gather(
    buf: npt.NDArray[np.uint8], start: npt.NDArray[np.int64], length: npt.NDArray[np.int64]
) -> npt.NDArray[np.uint8]:
    """The messages ``buf[start[i]:start[i] + length[i]]`` concatenated into one contiguous array."""
    n = len(start)
    if n == 0:
        return np.empty(0, dtype=np.uint8)
    first = int(length[0])
    if first < 256 and bool(np.all(length == first)):
        out: npt.NDArray[np.uint8] = buf[start[:, None] + np.arange(first)].reshape(-1)
        return out
    mv = memoryview(buf.data)
    joined = b"".join([mv[s : s + n_] for s, n_ in zip(start.tolist(), length.tolist(), strict=True)])
    return np.frombuffer(joined, dtype=np.uint8)
