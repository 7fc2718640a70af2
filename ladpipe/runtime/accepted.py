"""What the chair has accepted: the highest version of each artifact name loaded under a trusted signature.

A signature says who made an artifact, not that it is the latest: an older signed artifact put back in place
of a newer one verifies. So :meth:`ladpipe.runtime.AssistPolicy.load` refuses, after a trusted signature held,

- a version lower than the highest accepted for that name (a rollback), and
- the highest accepted version with another content hash (a version names one artifact: a second artifact
  under it is a rebuild that was never released, or a forgery of one),

unless the caller allows a rollback (``--allow-rollback``, ``allow_rollback=True``). A higher version is
recorded; an allowed rollback is not, so the highest accepted version stays what it was. Only a load under a
trusted signature reads or writes the record: the name and version of an unsigned artifact are whatever its
writer claimed, and recording them would let anyone who can write a folder lock the chair out of the lab's
releases.

The record is :data:`STATE_FILE` in ``$LADPIPE_STATE_DIR`` (default ``$XDG_STATE_HOME/ladpipe``, else
``~/.local/state/ladpipe``), JSON written atomically under a lock. Deleting an entry forgets that name. A
record that cannot be read or written refuses the load (one line naming the file): a chair that could not
remember what it accepted would accept any rollback after its next start.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import fcntl
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ladpipe.errors import FormatError, VerificationError
from ladpipe.io import atomic_path
from ladpipe.runtime.format import SEMVER, canonical_json, read_regular

__all__ = ["STATE_ENV", "STATE_FILE", "accept", "state_path", "version_key"]

STATE_ENV = "LADPIPE_STATE_DIR"
STATE_FILE = "accepted.json"
_STATE_FORMAT = "ladpipe-accepted"
_MAX_STATE_BYTES = 4 * 1024 * 1024
_STATE_FIX = "restore it, or delete it to forget every accepted version"

#: A pre-release identifier: numbers rank below words, numbers by value, words in ASCII order.
_Ident = tuple[int, int | str]


def state_path() -> Path:
    """The accepted-versions file: in ``$LADPIPE_STATE_DIR``, else ``$XDG_STATE_HOME/ladpipe``, else
    ``~/.local/state/ladpipe`` (an empty variable counts as unset)."""
    where = os.environ.get(STATE_ENV) or None
    if where is not None:
        return Path(where) / STATE_FILE
    base = os.environ.get("XDG_STATE_HOME") or None
    return (Path(base) if base else Path.home() / ".local" / "state") / "ladpipe" / STATE_FILE


def version_key(version: str) -> tuple[int, int, int, int, tuple[_Ident, ...]]:
    """A key that orders semantic versions by precedence: a pre-release before its release, build metadata
    ignored (``1.0.0-rc.1 < 1.0.0 == 1.0.0+lab``)."""
    match = SEMVER.fullmatch(version)
    if match is None:
        raise ValueError(f"{version!r} is not a semantic version")
    major, minor, patch, pre, _build = match.groups()
    idents = tuple((0, int(p)) if p.isdigit() else (1, p) for p in pre.split(".")) if pre else ()
    return int(major), int(minor), int(patch), 0 if pre else 1, idents


def accept(manifest: dict[str, Any], artifact: Path, *, allow_rollback: bool = False) -> None:
    """Refuse ``manifest`` if it rolls back what was accepted (see the module), else record it when it is the
    first or a higher version of its name; ``artifact`` is the folder named in messages."""
    state = state_path()
    if not _needs_record(_load(state), manifest, artifact, state, allow_rollback):
        return
    try:
        state.parent.mkdir(parents=True, exist_ok=True)
        with _locked(state):
            accepted = _load(state)  # again, under the lock: another load may have recorded meanwhile
            if _needs_record(accepted, manifest, artifact, state, allow_rollback):
                accepted[manifest["name"]] = {
                    "version": manifest["version"],
                    "content_hash": manifest["content_hash"],
                    "accepted": dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
                }
                _store(state, accepted)
    except OSError as err:
        raise VerificationError(
            f"cannot record the accepted version ({err.strerror or type(err).__name__})",
            path=state,
            fix=f"set {STATE_ENV} to a folder the chair can write",
        ) from err


def _needs_record(
    accepted: dict[str, dict[str, str]], manifest: dict[str, Any], artifact: Path, state: Path, allow: bool
) -> bool:
    """Whether ``manifest`` is a new name or a higher version; raise where it rolls back and that is not
    allowed."""
    name, version, digest = manifest["name"], manifest["version"], manifest["content_hash"]
    seen = accepted.get(name)
    try:
        new = version_key(version)
    except ValueError as err:
        raise VerificationError(
            f"version {version!r} is not a semantic version", path=artifact, fix="re-export it as X.Y.Z"
        ) from err
    if seen is None:
        return True
    old = version_key(seen["version"])  # checked when the record was read
    if new > old:
        return True
    if allow:
        return False
    if new < old:
        raise VerificationError(
            f"{name} {version} is older than {seen['version']}, the highest version this chair accepted "
            f"(recorded in {state})",
            path=artifact,
            fix="fetch the current release, or pass --allow-rollback (allow_rollback=True) to run it on purpose",
        )
    if digest != seen["content_hash"]:
        raise VerificationError(
            f"{name} {version} is not the artifact this chair accepted as {seen['version']} (content hash "
            f"{str(digest)[:19]}..., accepted {seen['content_hash'][:19]}..., recorded in {state})",
            path=artifact,
            fix="a version names one artifact: release it under a higher version, or pass --allow-rollback "
                "(allow_rollback=True) to run it on purpose",
        )
    return False


def _load(state: Path) -> dict[str, dict[str, str]]:
    """The accepted versions by name; ``{}`` before the first is recorded."""
    try:
        raw = read_regular(state, _MAX_STATE_BYTES)
    except FileNotFoundError:
        return {}
    except OSError as err:
        raise VerificationError(
            f"cannot read the accepted versions ({err.strerror or err})",
            path=state,
            fix=f"set {STATE_ENV} to a folder the chair can read and write",
        ) from err
    except ValueError as err:
        raise FormatError(f"the accepted versions are {err}", path=state, fix=_STATE_FIX) from err
    try:
        doc = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as err:
        raise FormatError(f"the accepted versions are not JSON: {err}", path=state, fix=_STATE_FIX) from err
    artifacts = doc.get("artifacts") if isinstance(doc, dict) and doc.get("format") == _STATE_FORMAT else None
    if not isinstance(artifacts, dict) or not all(_entry_ok(e) for e in artifacts.values()):
        raise FormatError(
            f"not a ladpipe accepted-versions file ({_STATE_FORMAT}, version 1)", path=state, fix=_STATE_FIX
        )
    return artifacts


def _entry_ok(entry: object) -> bool:
    return (
        isinstance(entry, dict)
        and isinstance(entry.get("version"), str)
        and SEMVER.fullmatch(entry["version"]) is not None
        and isinstance(entry.get("content_hash"), str)
    )


def _store(state: Path, accepted: dict[str, dict[str, str]]) -> None:
    """Write the record atomically and durably: a power cut leaves the old file or the new one."""
    doc = {"format": _STATE_FORMAT, "version": 1, "artifacts": accepted}
    with atomic_path(state) as tmp, tmp.open("wb") as fh:
        fh.write(canonical_json(doc) + b"\n")
        fh.flush()
        os.fsync(fh.fileno())


@contextlib.contextmanager
def _locked(state: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``state``'s lock file: two loads at once record one after the other."""
    with Path(f"{state}.lock").open("a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
