"""Format detection: a path -> the reader for it, or one clear error."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from ladpipe.errors import FormatError

if TYPE_CHECKING:
    from ladpipe.ingest.model import LogSource

__all__ = ["STORAGE_SUFFIXES", "folder_storage", "open_log", "session_name", "storage_files"]

SQLITE_MAGIC = b"SQLite format 3\x00"
ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
BAG_MAGIC = b"#ROSBAG V2.0\n"
LEGACY_MAGIC = b"#ROSRECORD V1.2"
STORAGE_SUFFIXES = (".db3", ".mcap", ".db3.zstd", ".mcap.zstd")  # the files of a ROS 2 bag folder
_SUFFIXES = (".mcap.zstd", ".db3.zstd", ".mcap", ".db3", ".bag", ".zstd")
FIX = "pass a .mcap, .bag or .db3 log or a ROS 2 bag folder"


def session_name(path: Path) -> str:
    """A log's default session id: its file (or folder) name without the log suffixes."""
    name = path.name
    for suffix in _SUFFIXES:
        if name.endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)]
    return path.stem or name


def _magic(path: Path) -> bytes:
    try:
        with path.open("rb") as f:
            return f.read(16)
    except OSError as err:
        raise FormatError(
            f"cannot read: {err.strerror or err}", path=path, fix="check the path and its permissions"
        ) from err


def folder_storage(folder: Path) -> list[Path]:
    """The storage files in a ROS 2 bag folder, by name (what its metadata.yaml lists, when it has none)."""
    return sorted(p for p in folder.iterdir() if p.is_file() and p.name.endswith(STORAGE_SUFFIXES))


def storage_files(path: Path) -> list[Path]:
    """The files whose bytes make up the log at ``path`` (for its sha256)."""
    if path.is_dir():
        from ladpipe.ingest.ros2dir import folder_files

        return folder_files(path)
    return [path]


def open_log(path: Path) -> LogSource:
    """Open any supported log; raise FormatError naming the file, the problem and the fix."""
    if not path.exists():
        raise FormatError("no such file or folder", path=path, fix="check the path")
    if path.is_dir():
        from ladpipe.ingest.ros2dir import Ros2Folder

        return Ros2Folder(path)
    magic = _magic(path)
    if not magic:
        raise FormatError("file is empty", path=path, fix=FIX)
    if magic.startswith(b"\x89MCAP"):
        from ladpipe.ingest.mcapfile import McapSource

        return McapSource(path)
    if magic.startswith(BAG_MAGIC):
        from ladpipe.ingest.bagfile import BagSource

        return BagSource(path)
    if magic.startswith(LEGACY_MAGIC):
        from ladpipe.ingest.bag12 import LegacyBagSource

        return LegacyBagSource(path)
    if magic.startswith(SQLITE_MAGIC) or magic.startswith(ZSTD_MAGIC):
        from ladpipe.ingest.db3file import open_storage

        return open_storage(path)
    raise FormatError("not a ROS log (neither MCAP, ROS 1 bag nor ROS 2 sqlite3)", path=path, fix=FIX)
