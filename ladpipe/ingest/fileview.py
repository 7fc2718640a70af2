"""A log file read by position (nothing heavy imported, so hashing can use it before the heavy imports)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import BinaryIO

from ladpipe.errors import FormatError

__all__ = ["FileView"]


class FileView:
    """An open file's bytes by position: ``os.pread`` copies, safe from any thread.

    Not memory-mapped: a mapped log that shrinks while it is read (a recorder rotating or truncating it)
    kills the process with SIGBUS at the first access past its new end, with no message and no cleanup.
    A read here that comes back short of the size the file had when opened is one clear error instead.
    """

    def __init__(self, f: BinaryIO, path: str | Path) -> None:
        self._fd = f.fileno()
        self._path = str(path)
        self._size = os.fstat(self._fd).st_size

    def view(self, pos: int, n: int) -> bytes:
        """``n`` bytes at ``pos`` (fewer only past the end the file had when opened)."""
        want = max(0, min(n, self._size - pos))
        data = os.pread(self._fd, want, pos) if want else b""
        if len(data) < want:
            now = os.fstat(self._fd).st_size
            raise FormatError(
                f"log shrank from {self._size} to {now} bytes while it was read",
                path=self._path,
                fix="a recorder is rotating or truncating it; copy the log, or wait for the recorder to stop",
            )
        return data

    def __len__(self) -> int:
        return self._size
