"""Atomic file output: never leave a half-written file over a good one."""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import glob
import json
import os
import shutil
import sys
import tempfile
import time
import zipfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ladpipe.errors import NO_ROOM, UsageError, os_error

__all__ = ["STALE_AFTER_S", "atomic_dir", "atomic_path", "clean_stale", "jsonable", "write_json", "write_npz"]


def _default_mode() -> int:
    """0666 less the process umask: the mode a plain ``open(..., "w")`` would give."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


STALE_AFTER_S = 2.0
"""A hidden temporary folder this old whose writer holds no lock on it is left by a crashed run."""


def _writable(dest: Path) -> None:
    """Make ``dest``'s parent folder, or raise one clean error (it is a file, under a file, not writable)."""
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        if not os.access(dest.parent, os.W_OK | os.X_OK):
            raise PermissionError(13, "Permission denied")
    except OSError as err:
        raise UsageError(
            f"cannot write {dest.name} here ({err.strerror or type(err).__name__})",
            path=dest.parent,
            fix="choose an output folder that is a folder you can write",
        ) from err


@contextlib.contextmanager
def atomic_path(dest: Path, *, mode: int | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``dest``; rename it over ``dest`` only if the block succeeds.

    The file gets ``mode`` (by default what a plain ``open`` would give): a private key passes 0600, set
    before the rename so it is never readable by others under its final name.
    """
    _writable(dest)
    if dest.is_dir():
        raise UsageError(
            "is a folder, not a file", path=dest, fix="pass a file path (the folder is left as it is)"
        )
    fd, tmp_name = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        with _named(dest):
            yield tmp
        tmp.chmod(_default_mode() if mode is None else mode)  # mkstemp makes 0600
        tmp.replace(dest)
    finally:
        tmp.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_dir(dest: Path) -> Iterator[Path]:
    """Yield a temporary folder beside ``dest``; swap it in for ``dest`` only if the block succeeds.

    The temporary folder is ``.<name>.<random>.tmp``, locked (``flock``) by its writer while it lives, so
    a later run can tell what a crashed one left (unlocked, see :func:`clean_stale`) from what a running
    one is writing, and removes only the former. Writers racing for one ``dest`` each move what is there
    aside under their own name and retry, so none fails and the last to finish wins.
    """
    _writable(dest)
    if dest.exists() and not dest.is_dir():
        raise UsageError("is a file, not a folder", path=dest, fix="remove it or choose another output folder")
    clean_stale(dest)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent))
    lock = os.open(tmp, os.O_RDONLY | os.O_DIRECTORY)
    fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    try:
        with _named(dest):
            yield tmp
        tmp.chmod(_default_mode() | 0o111)  # mkdtemp makes 0700
        _swap_in(tmp, dest)
    finally:
        os.close(lock)
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


@contextlib.contextmanager
def _named(dest: Path) -> Iterator[None]:
    """A full disk while ``dest`` is written becomes one error naming ``dest``: the libraries that write
    (pyarrow, zipfile, ``Path.write_text``) raise it without a file name."""
    try:
        yield
    except OSError as err:
        if err.errno not in NO_ROOM:
            raise
        raise os_error(err, dest) from err


def jsonable(obj: Any) -> Any:  # noqa: PLR0911  one return per JSON type
    """``obj`` as plain JSON values: numpy scalars as Python ones, small arrays as lists (larger ones as
    ``array[shape]``), NaN and infinities as null, anything else as its ``str``; dict keys as strings."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist()) if obj.size <= 64 else f"array{list(obj.shape)}"
    if isinstance(obj, np.generic):
        return jsonable(obj.item())
    if isinstance(obj, float):
        return obj if np.isfinite(obj) else None
    if obj is None or isinstance(obj, bool | int | str):
        return obj
    return str(obj)


def _swap_in(tmp: Path, dest: Path) -> None:
    """Put ``tmp`` at ``dest``: exchanged with what is there in one step (Linux ``renameat2``), so ``dest``
    never goes missing, not even after a crash; where the kernel or file system cannot exchange, what is
    there is moved aside first (under names only this writer uses)."""
    for _ in range(_SWAP_TRIES):
        try:
            exchanged = _exchange(tmp, dest)
        except FileNotFoundError:  # nothing at dest yet
            try:
                tmp.rename(dest)
                return
            except OSError as err:  # another writer's folder got there first: exchange with it
                if err.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                    raise
                continue
        if not exchanged:
            break
        shutil.rmtree(tmp, ignore_errors=True)  # tmp now holds what was at dest
        return
    _move_aside_and_rename(tmp, dest)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two existing paths atomically; False where unsupported. FileNotFoundError if ``b`` is missing."""
    if _RENAMEAT2 is None:
        return False
    if _RENAMEAT2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err == errno.ENOENT:
        raise FileNotFoundError(err, os.strerror(err), str(b))
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EPERM):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _renameat2() -> Any:
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


_AT_FDCWD, _RENAME_EXCHANGE = -100, 2
_RENAMEAT2 = _renameat2() if sys.platform == "linux" else None


def _move_aside_and_rename(tmp: Path, dest: Path) -> None:
    """Rename ``tmp`` to ``dest``, moving any folder there aside first (under names only this writer uses)."""
    aside: list[Path] = []
    try:
        for k in range(_SWAP_TRIES):
            old = tmp.with_name(f"{tmp.name[: -len('.tmp')]}.{k}.old")
            with contextlib.suppress(FileNotFoundError):
                dest.rename(old)
                aside.append(old)
            try:
                tmp.rename(dest)
                return
            except OSError as err:  # another writer swapped its folder in between: move that aside too
                if err.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                    raise
        raise UsageError(
            f"{_SWAP_TRIES} other writers replaced this folder while it was being swapped in",
            path=dest,
            fix="run one ingest per output folder at a time",
        )
    finally:
        for old in aside:
            shutil.rmtree(old, ignore_errors=True)


_SWAP_TRIES = 100


def clean_stale(dest: Path) -> list[Path]:
    """Remove what crashed writers of ``dest`` left beside it: unlocked ``.<name>.*.tmp`` folders (older
    than :data:`STALE_AFTER_S`) and ``.<name>.*.old`` folders. Returns what was removed."""
    removed = []
    now = time.time()
    for p in dest.parent.glob(f".{glob.escape(dest.name)}.*"):
        if not p.is_dir() or p.is_symlink():
            continue
        if p.name.endswith(".old") or (
            p.name.endswith(".tmp") and now - p.stat().st_mtime > STALE_AFTER_S and not _locked(p)
        ):
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
    return removed


def _locked(folder: Path) -> bool:
    """Whether a live writer holds ``folder``'s lock."""
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)
    return False


def write_json(dest: Path, obj: Any) -> None:
    """Write ``obj`` as stable, sorted, indented JSON, atomically."""
    with atomic_path(dest) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=True, allow_nan=False) + "\n", encoding="utf-8")


_EPOCH = (1980, 1, 1, 0, 0, 0)


def write_npz(path: Path, arrays: Mapping[str, npt.NDArray[Any]]) -> None:
    """Write ``arrays`` (sorted by name, uncompressed, fixed timestamps) so ``np.load(allow_pickle=False)``
    reads
    them back and the same arrays always give the same bytes."""
    with zipfile.ZipFile(path, mode="w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name in sorted(arrays):
            a = np.asarray(arrays[name])
            a = a if a.flags.c_contiguous else a.copy(order="C")
            if a.dtype.kind not in "biuf":
                raise TypeError(f"array {name!r} has dtype {a.dtype}: only numbers go into an artifact")
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_EPOCH)
            info.compress_type = zipfile.ZIP_STORED
            info.external_attr = 0o644 << 16
            with zf.open(info, mode="w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, a, allow_pickle=False)
