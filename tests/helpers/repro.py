"""Running the command-line tools as a lab does: the test environment's own executables first on PATH, and a
clean clone of the repository under `dvc repro`."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from tests.helpers.paths import REPO

#: The stages of dvc.yaml, in order.
STAGES = ("simulate", "ingest", "sync", "dataset", "sweep", "policy", "closed_loop", "report")


def tool_env() -> dict[str, str]:
    """This environment with the interpreter's folder first on PATH (`ladpipe`, `dvc`) and DVC's analytics off."""
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env.pop("DVC_NO_ANALYTICS", None)
    env["DVC_NO_ANALYTICS"] = "1"
    return env


def run_ok(cmd: list[str], cwd: Path, timeout: float = 1500) -> subprocess.CompletedProcess[str]:
    """Run ``cmd`` in ``cwd`` with :func:`tool_env`; fails the test with the tail of its output unless it exits 0."""
    proc = subprocess.run(cmd, cwd=cwd, env=tool_env(), capture_output=True, text=True, timeout=timeout, check=False)
    assert proc.returncode == 0, f"{' '.join(cmd)} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


def _merge(base: dict[str, Any], change: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in change.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def repro_clone(work: Path, overrides: dict[str, Any]) -> tuple[Path, str]:
    """Copy the working tree's files into ``work``, make it a git repository with ``overrides`` merged into
    params.yaml, run `dvc repro` once; returns the folder and the run's log."""
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    listed = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=REPO, capture_output=True,
                            check=True).stdout.decode().split("\0")
    for rel in filter(None, listed):
        src = REPO / rel
        if src.is_file():
            (work / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, work / rel)
    params = yaml.safe_load((work / "params.yaml").read_text())
    (work / "params.yaml").write_text(yaml.safe_dump(_merge(params, overrides), sort_keys=False))
    for cmd in (["git", "init", "-q"], ["git", "add", "-A"],
                ["git", "-c", "user.name=ci", "-c", "user.email=ci@localhost", "commit", "-qm", "clone"]):
        run_ok(cmd, work)
    log = run_ok(["dvc", "repro"], work)
    return work, log.stdout + log.stderr
