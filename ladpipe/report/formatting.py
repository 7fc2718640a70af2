"""How the report writes a number in a table or a sentence: one rule for every section, so the same value reads
the same everywhere (an en dash where there is none)."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["fmt", "pct"]


def fmt(value: Any, digits: int = 4) -> str:
    """``value`` with ``digits`` decimals if a float, as text otherwise; an en dash for None, NaN or infinity."""
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def pct(value: Any) -> str:
    """A fraction as a signed percentage (``+12.5 %``); an en dash for None, NaN or infinity."""
    return "–" if value is None or not np.isfinite(float(value)) else f"{100 * float(value):+.1f} %"

