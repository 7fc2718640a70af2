"""Which files make up a log: a log file is itself, a ROS 2 bag folder its storage files, in order.

Only light modules are imported here (the hasher lists a log's files before the heavy modules load).
"""

from __future__ import annotations

from pathlib import Path

from ladpipe.errors import FormatError

__all__ = ["STORAGE_SUFFIXES", "folder_files", "folder_storage", "storage_files"]

STORAGE_SUFFIXES = (".db3", ".mcap", ".db3.zstd", ".mcap.zstd")  # the files of a ROS 2 bag folder


def folder_storage(folder: Path) -> list[Path]:
    """The storage files in a ROS 2 bag folder, by name (what its metadata.yaml lists, when it has none)."""
    return sorted(p for p in folder.iterdir() if p.is_file() and p.name.endswith(STORAGE_SUFFIXES))


def folder_files(path: Path) -> list[Path]:
    """The storage files of a bag folder, in order: those its metadata.yaml lists, else those it holds."""
    from ladpipe.yamlfile import read_yaml  # yaml: only for folders

    meta = path / "metadata.yaml"
    if meta.is_file():
        doc = read_yaml(meta, FormatError, fix="check its YAML") or {}
        try:
            info = doc.get("rosbag2_bagfile_information", {})
            names = [str(n) for n in info.get("relative_file_paths", [])]
        except (AttributeError, TypeError) as err:
            raise FormatError(f"cannot read metadata.yaml: {err}", path=meta, fix="check its YAML") from err
        if names:
            files = [path / n for n in names]
            if info.get("compression_mode", "") == "FILE":
                files = [
                    f if f.exists() or f.name.endswith(".zstd") else f.with_name(f.name + ".zstd")
                    for f in files
                ]
            missing = [f.name for f in files if not f.exists()]
            if missing:
                raise FormatError(
                    f"storage files listed in metadata.yaml are missing: {missing}",
                    path=path,
                    fix="copy the whole bag folder",
                )
            return files
    files = folder_storage(path)
    if not files:
        raise FormatError(
            "folder holds no ROS 2 storage file (.db3, .mcap, .db3.zstd)",
            path=path,
            fix="pass a ROS 2 bag folder or a log file",
        )
    return files


def storage_files(path: Path) -> list[Path]:
    """The files whose bytes make up the log at ``path`` (for its sha256)."""
    return folder_files(path) if path.is_dir() else [path]
