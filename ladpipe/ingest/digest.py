"""The SHA-256 of each input log, computed on a background thread from the moment ingest starts.

Hashing releases the GIL, so it runs on the second core while the heavy modules (pyarrow, rosbags) are still
importing and, for later logs, while earlier ones are ingested. The hash itself is the runtime's
(:func:`ladpipe.io.sha256_file`, the one file hash of ladpipe). This module imports only the standard library,
so the console script starts it even before the command line is parsed (:func:`hash_ahead`).
"""

from __future__ import annotations

import hashlib
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

from ladpipe.ingest.storage import folder_storage

__all__ = ["HASH_BLOCK", "HashCancelledError", "Hasher", "hash_ahead", "sha256_files"]

HASH_BLOCK = 8 << 20  # read, hashed, then dropped: small blocks keep the peak low


class HashCancelledError(Exception):
    """Hashing stopped because the ingest ended first (an error elsewhere)."""


def _sha256_file(path: Path, stop: threading.Event | None) -> str:
    """One file's SHA-256 (:func:`ladpipe.io.sha256_file`, in ``HASH_BLOCK`` blocks), stopped with
    :class:`HashCancelledError` at the next block once ``stop`` is set. (:mod:`ladpipe.io` is imported on the
    hashing thread, so :func:`hash_ahead` returns at once.)
    """
    from ladpipe.io import sha256_file

    def check() -> None:
        if stop is not None and stop.is_set():
            raise HashCancelledError(str(path))

    return sha256_file(path, HASH_BLOCK, before_chunk=check)


_ahead: dict[str, Future[str]] = {}
_ahead_lock = threading.Lock()


def hash_ahead(paths: list[str]) -> None:
    """Start hashing these files now, on a daemon thread, for an ingest that will ask for them.

    For the console script, which knows the command line before the CLI's own modules load (typer and
    pydantic load on one core while the other idles). A folder stands for its storage files
    (a ROS 2 bag); other paths that are not regular files are left out. A hash nobody asks for is wasted
    work, never a wrong one (:func:`sha256_files` takes one only for the same file, unchanged in size and
    time). The thread never delays the process's exit.
    """
    jobs = []
    for path in _ahead_files(paths):
        try:
            st = path.stat()
        except OSError:
            continue
        key = _ahead_key(path, st.st_size, st.st_mtime_ns)
        with _ahead_lock:
            if key not in _ahead:
                future: Future[str] = Future()
                _ahead[key] = future
                jobs.append((path, future))
    if jobs:
        threading.Thread(target=_hash_jobs, args=(jobs,), name="ladpipe-sha256-ahead", daemon=True).start()


def _ahead_files(names: list[str]) -> list[Path]:
    files: list[Path] = []
    for name in names:
        try:
            path = Path(name).resolve()
            if path.is_dir():
                files.extend(folder_storage(path))
            elif path.is_file():
                files.append(path)
        except (OSError, RuntimeError, ValueError):
            continue
    return files


def _hash_jobs(jobs: list[tuple[Path, Future[str]]]) -> None:
    for path, future in jobs:
        if future.set_running_or_notify_cancel():
            try:
                future.set_result(_sha256_file(path, None))
            except BaseException as err:  # handed to whoever asks (who then hashes again itself)
                future.set_exception(err)


def _ahead_key(path: Path, size: int, mtime_ns: int) -> str:
    return f"{path}\0{size}\0{mtime_ns}"


def _hashed_ahead(path: Path) -> Future[str] | None:
    try:
        resolved = path.resolve()
        st = resolved.stat()
    except (OSError, RuntimeError):
        return None
    with _ahead_lock:
        return _ahead.pop(_ahead_key(resolved, st.st_size, st.st_mtime_ns), None)


def _sha256_or_ahead(path: Path, stop: threading.Event | None) -> str:
    """A hash :func:`hash_ahead` started for this very file, else one computed here."""
    future = _hashed_ahead(path)
    if future is not None:
        try:
            return future.result()
        except Exception:  # hashed again below, where the error is raised in context
            pass
    return _sha256_file(path, stop)


def sha256_files(paths: list[Path], stop: threading.Event | None = None) -> str:
    """SHA-256 of one file, or of the (name, sha256) list of several."""
    digests = [(path.name, _sha256_or_ahead(path, stop)) for path in paths]
    if len(digests) == 1:
        return digests[0][1]
    return hashlib.sha256("".join(f"{n}\0{d}\n" for n, d in digests).encode()).hexdigest()


class Hasher:
    """Hashes each log's files in turn on one background thread; :meth:`digest` waits for one of them.

    ``files_of`` runs on that thread too (a bad input's error is raised from :meth:`digest`, if ever
    asked for: the reader reports it first, in its own words).
    """

    def __init__(self, logs: list[Path], files_of: Callable[[Path], list[Path]]) -> None:
        self._stop = threading.Event()
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="ladpipe-sha256")
        self._futures: list[Future[str]] = [self._pool.submit(self._hash, log, files_of) for log in logs]

    def _hash(self, log: Path, files_of: Callable[[Path], list[Path]]) -> str:
        return sha256_files(files_of(log), self._stop)

    def digest(self, i: int) -> str:
        """The SHA-256 of log ``i`` (waits for it)."""
        return self._futures[i].result()

    def close(self) -> None:
        """Stop hashing (a hash still running ends at its next block) and join the thread."""
        self._stop.set()
        self._pool.shutdown(wait=True, cancel_futures=True)
