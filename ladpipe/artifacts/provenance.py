"""Where an artifact comes from: code revision, library versions and a reproducible creation time."""

from __future__ import annotations

import datetime as dt
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["created_utc", "git_info", "library_versions"]

_LIBRARIES = ("ladpipe", "numpy", "scipy", "scikit-learn", "torch", "pyarrow", "polars", "dvc")


def library_versions() -> dict[str, str]:
    """Python and the installed versions of the libraries that shape a policy."""
    out = {"python": platform.python_version()}
    for name in _LIBRARIES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        done = subprocess.run(
            ["git", *args], cwd=cwd, capture_output=True, text=True, check=False, timeout=10
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def git_info(cwd: Path) -> dict[str, Any]:
    """``{"revision": sha or None, "dirty": bool or None}`` of the repository holding ``cwd``."""
    rev = _git(["rev-parse", "HEAD"], cwd)
    if rev is None:
        return {"revision": None, "dirty": None}
    status = _git(["status", "--porcelain", "--untracked-files=no"], cwd)
    return {"revision": rev, "dirty": bool(status)}


def created_utc(source_time: str | None, cwd: Path) -> str:
    """An ISO-8601 UTC time that reruns reproduce: ``SOURCE_DATE_EPOCH``, else the source data's own time,
    else the last commit's time, else the Unix epoch."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    if epoch and epoch.strip().isdigit():
        stamp = dt.datetime.fromtimestamp(int(epoch), tz=dt.UTC)
    elif source_time:
        return str(source_time)
    else:
        commit = _git(["log", "-1", "--format=%ct"], cwd)
        stamp = dt.datetime.fromtimestamp(int(commit) if commit and commit.isdigit() else 0, tz=dt.UTC)
    return stamp.strftime("%Y-%m-%dT%H:%M:%SZ")
