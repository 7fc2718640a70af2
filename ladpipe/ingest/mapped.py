"""A log file memory-mapped read-only (standard library only, so hashing can use it before the heavy imports)."""

from __future__ import annotations

import mmap
from typing import BinaryIO

__all__ = ["MappedFile"]


class MappedFile:
    """An open file's bytes, memory-mapped read-only: slices without a copy, safe from any thread.

    Chunk bodies are decompressed (or, uncompressed, used) straight from the page cache instead of being
    read into fresh buffers first.
    """

    def __init__(self, f: BinaryIO) -> None:
        self._map = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        self._view = memoryview(self._map)

    def view(self, pos: int, n: int) -> memoryview:
        """``n`` bytes at ``pos`` (fewer at the end of the file)."""
        return self._view[pos : pos + n]

    def release(self, pos: int, end: int) -> None:
        """Drop ``pos:end`` from this process's resident memory (the page cache keeps it).

        Without this, every page read stays mapped and counted in the peak RSS until the file is closed,
        so memory would grow with the log. Views into the range stay valid (pages fault back in).
        """
        start = pos - pos % mmap.PAGESIZE
        end = min(end, len(self._map))
        if end > start:
            self._map.madvise(mmap.MADV_DONTNEED, start, end - start)

    def __len__(self) -> int:
        return len(self._map)

    def close(self) -> None:
        """Unmap, unless arrays still point into the map (then it goes with the last of them)."""
        try:
            self._view.release()
            self._map.close()
        except BufferError:
            pass
