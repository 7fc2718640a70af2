"""Format detection: a path -> the reader for it, picked by the magic bytes each reader declares, or one
clear error. A zstd-compressed ROS 2 storage file (``.db3.zstd``, ``.mcap.zstd``) is decompressed to a
temporary file first, then picked the same way."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

from ladpipe.errors import FormatError

if TYPE_CHECKING:
    from ladpipe.ingest.model import LogReader, LogSource

__all__ = ["open_log", "readers", "session_name"]

#: zstd's frame magic: a whole storage file compressed (a wrapper around a format, not a format).
ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
_SUFFIXES = (".mcap.zstd", ".db3.zstd", ".mcap", ".db3", ".bag", ".zstd")
FIX = "pass a .mcap, .bag or .db3 log or a ROS 2 bag folder"


def session_name(path: Path) -> str:
    """A log's default session id: its file (or folder) name without the log suffixes."""
    name = path.name
    for suffix in _SUFFIXES:
        if name.endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)]
    return path.stem or name


def readers() -> dict[bytes, type[LogReader]]:
    """Each format's magic bytes -> its reader (imported on first use: they load numpy)."""
    from ladpipe.ingest.bag12 import LegacyBagSource
    from ladpipe.ingest.bagfile import BagSource
    from ladpipe.ingest.db3file import Db3Source
    from ladpipe.ingest.mcapfile import McapSource

    return {cls.magic: cls for cls in (McapSource, BagSource, LegacyBagSource, Db3Source)}


def _magic(path: Path) -> bytes:
    try:
        with path.open("rb") as f:
            return f.read(16)
    except OSError as err:
        raise FormatError(
            f"cannot read: {err.strerror or err}", path=path, fix="check the path and its permissions"
        ) from err


def open_log(path: Path) -> LogSource:
    """Open any supported log; raise FormatError naming the file, the problem and the fix."""
    if not path.exists():
        raise FormatError("no such file or folder", path=path, fix="check the path")
    if path.is_dir():
        from ladpipe.ingest.ros2dir import Ros2Folder

        return Ros2Folder(path, open_log)
    magic = _magic(path)
    if not magic:
        raise FormatError("file is empty", path=path, fix=FIX)
    if magic.startswith(ZSTD_MAGIC):
        return _open_zstd(path)
    reader = _reader(magic)
    if reader is None:
        raise FormatError("not a ROS log (neither MCAP, ROS 1 bag nor ROS 2 sqlite3)", path=path, fix=FIX)
    return reader(path)


def _reader(magic: bytes) -> type[LogReader] | None:
    return next((cls for m, cls in readers().items() if magic.startswith(m)), None)


def _open_zstd(path: Path) -> LogReader:
    """A zstd-compressed ``.db3`` / ``.mcap``, decompressed to a temporary file the reader deletes on close."""
    import zstandard

    tmpdir = Path(tempfile.mkdtemp(prefix="ladpipe-"))
    inner = tmpdir / path.name.removesuffix(".zstd")
    try:
        with path.open("rb") as src, inner.open("wb") as dst:
            zstandard.ZstdDecompressor().copy_stream(src, dst)
        magic = _magic(inner)
    except (zstandard.ZstdError, OSError) as err:
        shutil.rmtree(tmpdir, ignore_errors=True)
        raise FormatError(
            f"zstd-compressed file does not decompress: {err}",
            path=path,
            fix="the file is damaged; re-copy it",
        ) from err
    reader = _reader(magic)
    if reader is None or reader.format not in ("db3", "mcap"):
        shutil.rmtree(tmpdir, ignore_errors=True)
        raise FormatError("zstd file holds neither sqlite3 nor MCAP", path=path, fix="pass a ROS 2 storage file")
    try:
        source = reader(inner, shown=path, cleanup=tmpdir)
    except BaseException:
        shutil.rmtree(tmpdir, ignore_errors=True)
        raise
    source.state.file_compression = "zstd"
    return source
