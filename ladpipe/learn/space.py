"""Declared, bounded hyper-parameter search spaces, sampled by Optuna.

A space is a mapping from a model parameter name to a :class:`Float`, :class:`Int` or :class:`Choice`. Bounds are
mandatory: unbounded spaces are what makes an equal-budget sweep impossible (an SVR with C = 600 can take minutes).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import optuna

__all__ = ["Choice", "Float", "Int", "Param", "sample", "space_doc"]


@dataclass(frozen=True)
class Float:
    """A float in ``[low, high]``, sampled on a log scale if ``log``."""

    low: float
    high: float
    log: bool = False


@dataclass(frozen=True)
class Int:
    """An integer in ``[low, high]``, sampled on a log scale if ``log``."""

    low: int
    high: int
    log: bool = False


@dataclass(frozen=True)
class Choice:
    """One of a few values (str, int, float or None)."""

    values: tuple[Any, ...]


Param = Float | Int | Choice


def sample(trial: optuna.Trial, space: Mapping[str, Param]) -> dict[str, Any]:
    """Draw one point of ``space`` through an Optuna trial."""
    out: dict[str, Any] = {}
    for name, p in space.items():
        if isinstance(p, Float):
            out[name] = trial.suggest_float(name, p.low, p.high, log=p.log)
        elif isinstance(p, Int):
            out[name] = trial.suggest_int(name, p.low, p.high, log=p.log)
        else:
            out[name] = trial.suggest_categorical(name, list(p.values))
    return out


def space_doc(space: Mapping[str, Param]) -> dict[str, Any]:
    """A JSON-friendly description of a space (for the per-cell results)."""
    out: dict[str, Any] = {}
    for name, p in space.items():
        if isinstance(p, Choice):
            out[name] = {"choice": list(p.values)}
        else:
            out[name] = {"low": p.low, "high": p.high, "log": p.log}
    return out
