"""Shares the hand-built ingested-session fixture of ``tests/sync`` with the interop tests."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

_PATH = Path(__file__).resolve().parents[1] / "sync" / "ingested_fixture.py"
if "ingested_fixture" not in sys.modules:
    _spec = importlib.util.spec_from_file_location("ingested_fixture", _PATH)
    assert _spec is not None and _spec.loader is not None
    _module = importlib.util.module_from_spec(_spec)
    sys.modules["ingested_fixture"] = _module
    _spec.loader.exec_module(_module)
