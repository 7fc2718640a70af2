"""The code stays lint-clean (ruff) and typed (mypy --strict), and the runtime never unpickles."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers.paths import REPO


def _tool(name: str) -> str:
    path = shutil.which(name, path=str(Path(sys.executable).parent)) or shutil.which(name)
    if path is None:
        pytest.skip(f"{name} is not installed (pip install -e '.[dev]')")
    return path


def test_ruff_clean() -> None:
    proc = subprocess.run([_tool("ruff"), "check", "--output-format", "concise", "."], cwd=REPO,
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stdout[-4000:]


@pytest.mark.slow
def test_mypy_strict_clean() -> None:
    proc = subprocess.run([_tool("mypy"), "ladpipe"], cwd=REPO, capture_output=True, text=True, check=False,
                          timeout=900)
    assert proc.returncode == 0, proc.stdout[-4000:]


def test_runtime_never_unpickles() -> None:
    banned = re.compile(r"import pickle|joblib|skops|torch\.load|allow_pickle=True"
                        r"|np\.load\((?:[^()]|\([^()]*\))*\)(?<!allow_pickle=False\))")  # one nested call allowed
    hits = [f"{p.relative_to(REPO)}:{i}: {line.strip()}" for p in sorted((REPO / "ladpipe" / "runtime").rglob("*.py"))
            for i, line in enumerate(p.read_text().splitlines(), 1) if banned.search(line)]
    assert not hits, hits


def _lock() -> dict[str, str]:
    pins: dict[str, str] = {}
    for line in (REPO / "requirements-lock.txt").read_text(encoding="utf-8").splitlines():
        if line.strip() and not line.startswith("#"):
            name, _, version = line.partition("==")
            pins[re.sub(r"[-_.]+", "-", name).lower()] = version.strip()
    return pins


def test_judging_tools_are_pinned_and_locked() -> None:
    """ruff, mypy and pytest are pinned exactly in pyproject.toml, at the versions the lock records."""
    import tomllib

    project = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    pins = {}
    for req in project["optional-dependencies"]["dev"]:
        pin = re.fullmatch(r"([A-Za-z0-9_.-]+)==([^\s;]+)", req)
        if pin:
            pins[pin.group(1)] = pin.group(2)
    lock = _lock()
    for tool in ("ruff", "mypy", "pytest"):
        assert tool in pins, f"{tool} is not pinned with == in pyproject.toml's dev extra"
        assert lock.get(tool) == pins[tool], f"{tool}: pyproject pins {pins[tool]}, the lock {lock.get(tool)}"


def test_environment_is_the_lock() -> None:
    """The test run uses the locked environment (README: pip install -c requirements-lock.txt ...)."""
    from importlib.metadata import PackageNotFoundError, version

    wrong = []
    for name, pinned in sorted(_lock().items()):
        try:
            have = version(name)
        except PackageNotFoundError:
            wrong.append(f"{name}: not installed (lock {pinned})")
            continue
        if have.split("+")[0] != pinned:
            wrong.append(f"{name}: {have} installed, lock {pinned}")
    assert not wrong, "install with -c requirements-lock.txt (README): " + "; ".join(wrong[:10])
