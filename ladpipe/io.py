"""Output folders and files: written beside their destination and swapped in whole, and only where ladpipe
owns the destination.

Ownership: every folder ladpipe writes carries :data:`MARKER`. An output folder may be absent, empty or
marked; anything else (a user's folder, an output of an earlier ladpipe without the marker) is refused, as is
an output that is, holds or lies inside one of the command's inputs (:func:`claim`). Names that come from
inputs and become paths (session ids, courses) pass :func:`safe_name` first.

Reading back: :func:`read_json` for the JSON files stages write, :func:`sha256_file` for the hash of any file
(a log's provenance, a dataset table, an artifact's arrays).
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import glob
import hashlib
import json
import math
import os
import re
import shutil
import sys
import tempfile
import time
import zipfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ladpipe.errors import NO_ROOM, DataError, FormatError, LadpipeError, UsageError, os_error

if TYPE_CHECKING:
    import numpy.typing as npt

__all__ = [
    "MARKER",
    "MARKER_TEXT",
    "NAME_MAX",
    "NAME_RULE",
    "STALE_AFTER_S",
    "atomic_dir",
    "atomic_path",
    "claim",
    "clean_stale",
    "exclusive",
    "is_marker",
    "jsonable",
    "mark_owned",
    "name_problem",
    "owned_dir",
    "read_json",
    "safe_name",
    "sha256_file",
    "write_json",
    "write_npz",
]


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


MARKER = ".ladpipe-output"
"""The file in every folder ladpipe writes: the folder is ladpipe's to replace or write into."""

MARKER_TEXT = b"ladpipe wrote this folder and may replace it whole; without this file it refuses to write here.\n"

NAME_MAX = 100
"""The longest name from an input that becomes a file or folder name."""

_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")
NAME_RULE = f"letters, digits, '_', '-' and '.', not starting with '.' or '-', at most {NAME_MAX} characters"


def name_problem(name: object) -> str | None:
    """Why ``name`` cannot be one component of an output path (None if it can): only ASCII letters, digits,
    ``_``, ``-`` and ``.``, so no separator, no ``..``, no hidden or option-like name, nothing a file system
    or a DVC remote spells differently."""
    if not isinstance(name, str) or not name:
        return "is empty"
    if len(name) > NAME_MAX:
        return f"is {len(name)} characters long"
    if not _NAME.fullmatch(name):
        return "is not one plain name"
    return None


def safe_name(name: str, *, what: str, path: str | Path | None = None) -> str:
    """``name``, checked by :func:`name_problem`; a :class:`DataError` naming ``what`` it is otherwise."""
    problem = name_problem(name)
    if problem is not None:
        raise DataError(f"{what} {name!r} {problem}", path=path, fix=f"it names an output file: use {NAME_RULE}")
    return name


def is_marker(path: Path) -> bool:
    """Whether ``path`` is a regular file holding exactly :data:`MARKER_TEXT` (a DVC cache link to one too)."""
    try:
        return path.is_file() and path.stat().st_size == len(MARKER_TEXT) and path.read_bytes() == MARKER_TEXT
    except OSError:
        return False


def _foreign(dest: Path) -> str | None:
    """The first name in the folder ``dest`` when it holds anything and no marker; None if ladpipe may write."""
    try:
        if not dest.is_dir() or is_marker(dest / MARKER):
            return None
        names = [p.name for p in dest.iterdir()]
    except OSError as err:
        raise UsageError(
            f"cannot read the output folder ({err.strerror or type(err).__name__})",
            path=dest,
            fix="choose an output folder you can read and write",
        ) from err
    return min(names) if names else None


def claim(dest: Path, *, inputs: Iterable[str | Path] = ()) -> None:
    """Refuse ``dest`` as an output folder unless it is absent, empty or marked by ladpipe (:data:`MARKER`),
    and is none of ``inputs``, holds none and lies inside none. Touches nothing.

    A folder without the marker may be a user's (a project, a thesis) or an output of a ladpipe that wrote
    no marker: either way replacing it could delete what nobody can restore, so the user decides.
    """
    if dest.exists() and not dest.is_dir():
        raise UsageError("is a file, not a folder", path=dest, fix="remove it or choose another output folder")
    here = dest.resolve()
    for item in inputs:
        there = Path(item).resolve()
        how = "is" if here == there else "holds" if here in there.parents else "lies inside" if there in (
            here.parents) else None
        if how is not None:
            raise UsageError(
                f"the output folder {how} the input {item}",
                path=dest,
                fix="choose an output folder apart from the inputs",
            )
    name = _foreign(dest)
    if name is not None:
        raise UsageError(
            f"the output folder holds {name!r}, which ladpipe did not write (the folder has no {MARKER})",
            path=dest,
            fix="choose an empty or new folder, or delete this one yourself if it is an older ladpipe's output",
        )


def owned_dir(dest: Path, *, inputs: Iterable[str | Path] = ()) -> Path:
    """``dest`` claimed (:func:`claim`), created and marked, for a stage that writes into it in place."""
    claim(dest, inputs=inputs)
    _mark(dest)
    return dest


def mark_owned(dest: Path) -> None:
    """Mark ``dest`` as ladpipe's output, for a command that claimed it (:func:`claim`) and has written into it
    in place, so that its next run may write there again."""
    _mark(dest)


def _mark(dest: Path) -> None:
    """Create ``dest`` and its marker; the marker is written beside ``dest`` and renamed in, so a run claiming
    ``dest`` meanwhile sees it empty or marked, never holding a half-written file."""
    marker = dest / MARKER
    _writable(marker)
    if is_marker(marker):
        return
    fd, name = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".mark", dir=dest.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(MARKER_TEXT)
        Path(name).chmod(_default_mode())
        Path(name).replace(marker)
    finally:
        Path(name).unlink(missing_ok=True)


@contextlib.contextmanager
def exclusive(lock: Path, *, what: str) -> Iterator[None]:
    """Hold an exclusive ``flock`` on the file ``lock`` (created if missing) for the block; while another
    process holds it, say so on stderr (``what`` is held) and wait for it."""
    _writable(lock)
    fd = os.open(lock, os.O_RDONLY | os.O_CREAT, _default_mode())  # flock needs no write access
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            print(f"waiting: {lock.parent}: another run is writing {what}", file=sys.stderr, flush=True)
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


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
def atomic_dir(dest: Path, *, inputs: Iterable[str | Path] = ()) -> Iterator[Path]:
    """Yield a temporary folder beside ``dest``; swap it in for ``dest`` only if the block succeeds.

    ``dest`` must be ladpipe's (:func:`claim`, with the command's ``inputs``), before anything is written
    and again just before the swap; the temporary folder starts with the marker, so what is swapped in is
    ladpipe's to replace next time.

    The temporary folder is ``.<name>.<random>.tmp``, locked (``flock``) by its writer while it lives, so
    a later run can tell what a crashed one left (unlocked, see :func:`clean_stale`) from what a running
    one is writing, and removes only the former. Writers racing for one ``dest`` each move what is there
    aside under their own name and retry, so none fails and the last to finish wins.
    """
    claim(dest, inputs=inputs)
    _writable(dest)
    clean_stale(dest)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent))
    lock = os.open(tmp, os.O_RDONLY | os.O_DIRECTORY)
    fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    try:
        with _named(dest):
            (tmp / MARKER).write_bytes(MARKER_TEXT)
            yield tmp
        tmp.chmod(_default_mode() | 0o111)  # mkdtemp makes 0700
        claim(dest)  # still ladpipe's (or gone): the swap deletes what is there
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
    import numpy as np  # here, not above: the ingest front door imports this module before numpy is needed

    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist()) if obj.size <= 64 else f"array{list(obj.shape)}"
    if isinstance(obj, np.generic):
        return jsonable(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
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


def read_json(path: Path, *, fix: str, missing_ok: bool = False, error: type[LadpipeError] = DataError) -> Any:
    """The parsed JSON document at ``path``, the one reader of the JSON files stages write (beside
    :func:`write_json`). A missing file gives ``None`` with ``missing_ok``; otherwise a missing, unreadable or
    broken file is one ``error`` line naming it, with ``fix``."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as err:
        if missing_ok:
            return None
        raise error("not found", path=path, fix=fix) from err
    except UnicodeDecodeError as err:
        raise error(f"not UTF-8 text: {err}", path=path, fix=fix) from err
    except OSError as err:
        raise error(os_error(err, path).what, path=path, fix=fix) from err
    try:
        return json.loads(text)
    except ValueError as err:
        raise error(f"not valid JSON: {err}", path=path, fix=fix) from err


def sha256_file(path: Path, chunk: int = 1 << 20, *, before_chunk: Callable[[], None] | None = None) -> str:
    """Hex sha256 of a file as it was when opened, read ``chunk`` bytes at a time (memory stays flat whatever its
    size; ``os.pread``, so any thread may hash). A file that grows meanwhile (a recorder still writing) hashes as
    it was; one that shrinks is a :class:`~ladpipe.errors.FormatError`, never a hash of fewer bytes.
    ``before_chunk`` runs before each chunk: a caller that must stop early raises from it."""
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        fd = fh.fileno()
        size = os.fstat(fd).st_size
        for pos in range(0, size, chunk):
            if before_chunk is not None:
                before_chunk()
            want = min(chunk, size - pos)
            block = os.pread(fd, want, pos)
            if len(block) < want:
                raise FormatError(f"shrank from {size} to {os.fstat(fd).st_size} bytes while it was hashed",
                                  path=path, fix="something is truncating it: copy the file, or wait for the "
                                                 "writer to stop")
            digest.update(block)
    return digest.hexdigest()



def write_json(dest: Path, obj: Any) -> None:
    """Write ``obj`` as stable, sorted, indented JSON, atomically."""
    with atomic_path(dest) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=True, allow_nan=False) + "\n", encoding="utf-8")


_EPOCH = (1980, 1, 1, 0, 0, 0)


def write_npz(path: Path, arrays: Mapping[str, npt.NDArray[Any]]) -> None:
    """Write ``arrays`` (sorted by name, uncompressed, fixed timestamps) so ``np.load(allow_pickle=False)``
    reads
    them back and the same arrays always give the same bytes."""
    import numpy as np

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
