"""Counts of the hostile corpus: cases tried, clean errors, tracebacks, messages lost (printed at the end)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator

import pytest

TALLY: Counter[str] = Counter()


@pytest.fixture
def tally() -> Counter[str]:
    """The corpus-wide counter each hostile test adds its cases to."""
    return TALLY


@pytest.fixture(scope="session", autouse=True)
def _report_tally() -> Iterator[None]:
    yield
    if TALLY:
        print("\nhostile corpus: " + ", ".join(f"{k} {v}" for k, v in sorted(TALLY.items())))
