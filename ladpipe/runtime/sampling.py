"""Causal sampling, once: which sample of a stream a time may use, for the pipeline and for the chair.

The rule: a stream sampled at time ``t`` gives its latest message at or before ``t``, and only if that message
is at most the stream's maximum age old; never a later one. A protocol compiles to a :class:`SamplingPlan`
(each stream: role, topics, the columns it gives, its maximum age, and whether it is taken at the tick or at the
tick minus the demonstrator's reaction delay) and, where a protocol has gaze, its :class:`GazeRule` (when an
estimate is usable). Every age is integer nanoseconds, rounded once when the protocol compiles. ``ladpipe sync``
runs the plan over whole recorded columns with :func:`latest_at_or_before`; the chair runs it over live messages
with :class:`LiveSampler`. Both call :func:`fresh`, and sync, the dataset's filter and the chair all decide gaze
with :meth:`GazeRule.reasons`, so training and the chair cannot disagree about which sample is usable. numpy only.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ladpipe.arrays import I64

__all__ = [
    "AT_TICK",
    "DELAYED",
    "GAZE_REASONS",
    "MAX_SILENCE_NS",
    "GazeRule",
    "LiveSampler",
    "SamplingPlan",
    "StreamPlan",
    "fresh",
    "latest_at_or_before",
]


#: A stream taken at the tick (the target and the states that weight it).
AT_TICK = "tick"
#: A stream taken as of the tick minus the demonstrator's reaction delay (what the demonstrator saw).
DELAYED = "delayed"
#: Messages this long apart from the rest of a recording are not part of it (a bogus or far-off log time).
MAX_SILENCE_NS = 600 * 1_000_000_000


def fresh(now_ns: int, sample_ns: int, max_age_ns: int) -> bool:
    """Whether a sample stamped ``sample_ns`` may be used at ``now_ns``: not from the future, at most
    ``max_age_ns`` old."""
    age = now_ns - sample_ns
    return 0 <= age <= max_age_ns


def latest_at_or_before(times: I64, query: I64, max_age_ns: int) -> tuple[I64, I64]:
    """For each query time, the index of the latest of ``times`` at or before it (``-1`` where none is fresh)
    and its age ``query - time`` (``-1`` where none).

    ``times`` must be sorted (non-decreasing); among equal times the last one wins, as the last message
    received would on the chair. This is :func:`fresh` applied to the one candidate a sorted stream can offer.
    """
    t = np.asarray(times, dtype=np.int64)
    q = np.asarray(query, dtype=np.int64)
    idx = np.searchsorted(t, q, side="right").astype(np.int64) - 1
    has = idx >= 0
    age = np.full(q.shape, -1, dtype=np.int64)
    age[has] = q[has] - t[idx[has]]
    ok = has & (age <= max_age_ns)
    idx[~ok] = -1
    age[~ok] = -1
    return idx, age


#: Why a gaze estimate is not usable, in the order the rule checks: code ``k`` (1-based) is ``GAZE_REASONS[k-1]``.
GAZE_REASONS = ("gaze_missing", "gaze_invalid", "gaze_stale", "gaze_low_confidence")


def _age_ns(doc: Mapping[str, Any], key: str) -> int:
    """A non-negative integer number of nanoseconds from a plan document (``<key>_ns``; ``<key>_ms`` in a plan
    written before ages were stored as integers, rounded once here)."""
    if f"{key}_ns" in doc:
        value = doc[f"{key}_ns"]
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f"{key}_ns must be a non-negative integer, got {value!r}")
        return value
    ms = float(doc[f"{key}_ms"])
    if not (ms >= 0 and np.isfinite(ms)):
        raise ValueError(f"{key}_ms must be a finite non-negative number, got {ms!r}")
    return round(ms * 1e6)


@dataclass(frozen=True)
class GazeRule:
    """When a gaze estimate is usable: present, flagged valid with a finite yaw, fresh (:func:`fresh` at
    ``max_age_ns``) and confident enough (at least ``min_confidence`` where the tracker reports a confidence; a
    NaN confidence is not).

    The one rule: sync's ``gaze_ok``, the dataset's gaze filter, the delay estimate and the chair's gaze fallback
    all call :meth:`reasons`.
    """

    max_age_ns: int
    min_confidence: float = 0.0

    def reasons(self, yaw: npt.ArrayLike, valid: npt.ArrayLike | None, confidence: npt.ArrayLike | None,
                age_ns: npt.ArrayLike | None, present: npt.ArrayLike | None = None) -> npt.NDArray[np.int8]:
        """Per estimate, 0 where usable, else the 1-based index into :data:`GAZE_REASONS` of the first failed
        check. ``valid``/``confidence`` NaN-free where given (``None``: the tracker reports none, so valid and
        confident); ``age_ns``: the estimate's age at its use (``None``: not aged); ``present``: where an
        estimate exists at all (default: everywhere)."""
        y = np.atleast_1d(np.asarray(yaw, dtype=np.float64))
        n = y.shape[0]
        has = np.ones(n, dtype=bool) if present is None else np.atleast_1d(np.asarray(present, dtype=bool))
        ok_flag = np.ones(n, dtype=bool) if valid is None else np.atleast_1d(np.asarray(valid, dtype=bool))
        invalid = ~ok_flag | ~np.isfinite(y)
        if age_ns is None:
            stale = np.zeros(n, dtype=bool)
        else:
            age = np.atleast_1d(np.asarray(age_ns, dtype=np.int64))
            stale = (age < 0) | (age > self.max_age_ns)
        if confidence is None:
            low = np.zeros(n, dtype=bool)
        else:
            conf = np.atleast_1d(np.asarray(confidence, dtype=np.float64))
            low = ~(conf >= self.min_confidence)  # NaN compares False: not confident
        out = np.zeros(n, dtype=np.int8)
        for code, failed in ((4, low), (3, stale), (2, invalid), (1, ~has)):  # the first failed check wins
            out[failed] = code
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"max_age_ns": self.max_age_ns, "min_confidence": self.min_confidence}

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> GazeRule:
        conf = float(doc.get("min_confidence", 0.0))
        if not np.isfinite(conf):
            raise ValueError(f"gaze min_confidence must be finite, got {conf!r}")
        return cls(max_age_ns=_age_ns(doc, "max_age"), min_confidence=conf)


@dataclass(frozen=True)
class StreamPlan:
    """One stream of the plan: its role, topic(s), the synced columns it gives (column -> field path), the
    maximum age of a usable sample, whether it is a state (held until replaced: the help button), and when it
    is taken (:data:`AT_TICK` or :data:`DELAYED`)."""

    role: str
    topics: tuple[str, ...]
    columns: Mapping[str, str]
    max_age_ns: int
    when: str = DELAYED
    state: bool = False

    def to_dict(self) -> dict[str, Any]:
        return {
            "role": self.role,
            "topics": list(self.topics),
            "columns": dict(self.columns),
            "max_age_ns": self.max_age_ns,
            "when": self.when,
            "state": self.state,
        }

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> StreamPlan:
        when = str(doc.get("when", DELAYED))
        if when not in (AT_TICK, DELAYED):
            raise ValueError(f"stream 'when' must be {AT_TICK!r} or {DELAYED!r}, got {when!r}")
        return cls(
            role=str(doc["role"]),
            topics=tuple(str(t) for t in doc["topics"]),
            columns={str(k): str(v) for k, v in dict(doc.get("columns") or {}).items()},
            max_age_ns=_age_ns(doc, "max_age"),
            when=when,
            state=bool(doc.get("state", False)),
        )


@dataclass(frozen=True)
class SamplingPlan:
    """What a protocol compiles to: the grid period and every stream's sampling rule.

    ``delay_ns`` is the demonstrator's reaction delay applied to :data:`DELAYED` streams when building the
    dataset (sync samples them at the target's own sample time minus it, ``ladpipe.sync.session``); on the chair
    the policy acts on current inputs, so the chair runs the plan with a delay of 0.
    """

    period_ns: int
    streams: tuple[StreamPlan, ...]
    delay_ns: int = 0
    gaze: GazeRule | None = None

    def stream(self, role: str) -> StreamPlan | None:
        return next((s for s in self.streams if s.role == role), None)

    def max_age_ns(self, role: str) -> int | None:
        """The role's maximum age, ``None`` where the plan has no such stream."""
        s = self.stream(role)
        return None if s is None else s.max_age_ns

    def with_delay(self, delay_ns: int) -> SamplingPlan:
        return SamplingPlan(self.period_ns, self.streams, int(delay_ns), self.gaze)

    def to_dict(self) -> dict[str, Any]:
        return {
            "period_ns": self.period_ns,
            "delay_ms": self.delay_ns / 1e6,
            "streams": [s.to_dict() for s in self.streams],
            "gaze": None if self.gaze is None else self.gaze.to_dict(),
        }

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> SamplingPlan:
        gaze = doc.get("gaze")
        return cls(
            period_ns=int(doc["period_ns"]),
            streams=tuple(StreamPlan.from_dict(s) for s in doc["streams"]),
            delay_ns=round(float(doc.get("delay_ms", 0.0)) * 1e6),
            gaze=None if gaze is None else GazeRule.from_dict(gaze),
        )


class LiveSampler:
    """The plan over live messages: the latest message of each topic, handed out only while :func:`fresh`.

    ``update`` is called as messages arrive (receive time on the chair's clock); ``get`` returns
    ``(time, message)`` of the latest message of a topic usable at ``now_ns`` under its stream's maximum age, or
    ``None``. Messages that arrive out of order never replace a later one.
    """

    def __init__(self, plan: SamplingPlan) -> None:
        self.plan = plan
        self._max_age: dict[str, int] = {t: s.max_age_ns for s in plan.streams for t in s.topics}
        self._latest: dict[str, tuple[int, Any]] = {}

    @property
    def topics(self) -> tuple[str, ...]:
        return tuple(self._max_age)

    def update(self, topic: str, t_ns: int, message: Any) -> None:
        held = self._latest.get(topic)
        if held is None or t_ns >= held[0]:
            self._latest[topic] = (t_ns, message)

    def has(self, topic: str) -> bool:
        return topic in self._latest

    def get(self, topic: str, now_ns: int) -> tuple[int, Any] | None:
        held = self._latest.get(topic)
        if held is None:
            return None
        limit = self._max_age.get(topic)
        if limit is not None and not fresh(now_ns, held[0], limit):
            return None
        return held

    def latest(self, topic: str) -> tuple[int, Any] | None:
        """The latest message of ``topic`` whatever its age (for reporting what was stale)."""
        return self._latest.get(topic)
