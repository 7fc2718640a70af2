"""Where the repository and the third-party recordings lie."""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SHARED = REPO.parent / "shared"
REALDATA = SHARED / "realdata"
