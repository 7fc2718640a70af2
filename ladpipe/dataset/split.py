"""Which sessions train, which test, which are left out; leave-one-course-out folds."""

from __future__ import annotations

from typing import Any

from ladpipe.protocol import Protocol

__all__ = ["session_split"]



def _pick(
    value: Any, choices: tuple[tuple[str | None, tuple[Any, ...]], ...], what: str
) -> tuple[str | None, str]:
    for label, values in choices:
        if value is not None and value in values:
            return label, f"{what} {value} -> {label or 'excluded'}"
    return None, f"{what} {value!r} is in no split"


def session_split(keys: dict[str, Any], protocol: Protocol) -> tuple[str | None, str]:
    """``("train" | "test" | None, why)`` for one session; ``None`` means excluded (practice, unlisted).

    Laps decide where the protocol lists any (the one-shot protocol), else the split key (``course``).
    """
    s = protocol.split
    role = str(keys.get("role"))
    if role in s.exclude_roles:
        return None, f"role {role!r} excluded by the protocol"
    if s.train_laps or s.test_laps or s.practice_laps:
        lap = keys.get("lap")
        lap = None if lap is None else int(lap)
        return _pick(lap, ((None, s.practice_laps), ("train", s.train_laps), ("test", s.test_laps)), "lap")
    value = keys.get(s.key)
    return _pick(None if value is None else str(value), (("train", s.train), ("test", s.test)), s.key)
