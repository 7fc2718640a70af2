"""Shared test helpers: where the repository and the third-party recordings lie."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
REALDATA = SHARED / "realdata"


@pytest.fixture
def realdata() -> Path:
    """The folder of third-party recordings; skips the test where ../shared is absent."""
    if not REALDATA.is_dir():
        pytest.skip(f"{REALDATA} is absent (third-party recordings live beside the repo, never in it)")
    return REALDATA
