"""The code stays lint-clean (ruff) and typed (mypy --strict), and the runtime never unpickles."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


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
    banned = re.compile(r"import pickle|joblib|skops|torch\.load|allow_pickle=True|np\.load\([^)]*\)(?<!False\))")
    hits = [f"{p.relative_to(REPO)}:{i}: {line.strip()}" for p in sorted((REPO / "ladpipe" / "runtime").rglob("*.py"))
            for i, line in enumerate(p.read_text().splitlines(), 1) if banned.search(line)]
    assert not hits, hits
