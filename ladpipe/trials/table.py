"""Table II: the trials' figures per track and condition, and the improvement over driving without help.

Every session of the given sessions.yaml files that names a ``condition`` is a trial
(:func:`ladpipe.trials.measure.measure_trial`). Rows are per day, track (its ``track``, or its ``course`` where
it has none) and condition, then an ``all`` group pooling the day's tracks when there are several: as in the
paper, each day's help is compared with that day's driving without help, since a driver's form changes from day
to day. Each row holds the number
of trials (``n``) and of finished ones (``finished``), every figure's mean and sample standard deviation
(``<figure>_mean``, ``<figure>_std``; ``ddof=1``, 0 for one trial; over the trials that have the figure) and, for
help conditions, ``improvement = 1 - mean(completion) / mean(completion without help)`` on the same track and day (the
paper's "improvement due to help": positive is faster) with a 95 % percentile bootstrap interval
(``improvement_low``, ``improvement_high``): both conditions' finished trials resampled with replacement,
``trials.bootstrap`` times, seeded by ``trials.seed``, so the interval is the same on every run.

Nothing here reads the simulator's ``sim:`` keys; :func:`cross_check` compares the log-derived completion times
with them where they exist.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ladpipe.errors import DataError
from ladpipe.protocol import Protocol
from ladpipe.sessions import CONDITIONS, Session, read_sessions
from ladpipe.trials.measure import TrialFigures, measure_trial

__all__ = ["FIGURES", "TrialsTable", "cross_check", "improvement", "read_trials", "trials_table"]

#: The per-trial figures summarised per track and condition.
FIGURES = (
    "completion_s",
    "path_m",
    "clearance_min_m",
    "clearance_mean_m",
    "safety_stops",
    "collisions",
    "help_requests",
    "fallbacks",
    "jerk_rms",
)


@dataclass(frozen=True)
class TrialsTable:
    """Each trial's figures and the rows per track and condition (see the module docstring)."""

    protocol: str
    trials: list[TrialFigures]
    rows: list[dict[str, Any]]

    def to_dict(self) -> dict[str, Any]:
        return {"protocol": self.protocol, "trials": [t.to_dict() for t in self.trials], "rows": self.rows}


def _mean_std(values: Sequence[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    arr = np.asarray(values, dtype=np.float64)
    return float(arr.mean()), float(arr.std(ddof=1)) if arr.size > 1 else 0.0


def improvement(
    helped: Sequence[float], alone: Sequence[float], *, resamples: int, seed: int
) -> tuple[float, float, float]:
    """``1 - mean(helped) / mean(alone)`` and its 95 % percentile bootstrap interval (each sample resampled
    with replacement ``resamples`` times from a generator seeded by ``seed``)."""
    h, a = np.asarray(helped, dtype=np.float64), np.asarray(alone, dtype=np.float64)
    point = 1.0 - float(h.mean()) / float(a.mean())
    rng = np.random.default_rng(seed)
    hb = rng.choice(h, size=(resamples, h.size)).mean(axis=1)
    ab = rng.choice(a, size=(resamples, a.size)).mean(axis=1)
    low, high = np.percentile(1.0 - hb / ab, [2.5, 97.5])
    return point, float(low), float(high)


def _row(
    track: str, day: int, cond: str, runs: list[TrialFigures], *, alone: list[float], protocol: Protocol
) -> dict[str, Any]:
    times = [float(r.completion_s) for r in runs if r.completion_s is not None]
    row: dict[str, Any] = {"track": track, "day": day, "condition": cond, "n": len(runs), "finished": len(times)}
    for name in FIGURES:
        values = [float(v) for r in runs if (v := getattr(r, name)) is not None]
        row[f"{name}_mean"], row[f"{name}_std"] = _mean_std(values)
    row["completion_times_s"] = times
    ticks = [r.help_ticks for r in runs if r.help_ticks is not None]
    row["help_ticks"] = sum(ticks) if ticks else None
    row["jerk_topic"] = next((r.jerk_topic for r in runs if r.jerk_topic), None)
    point = low = high = None
    if cond != "nohelp" and times and alone:
        tr = protocol.trials
        point, low, high = improvement(times, alone, resamples=tr.bootstrap, seed=tr.seed)
    row.update(improvement=point, improvement_low=low, improvement_high=high)
    return row


def _rows(trials: list[TrialFigures], protocol: Protocol) -> list[dict[str, Any]]:
    rows = []
    for day in sorted({t.day for t in trials}):
        today = [t for t in trials if t.day == day]
        tracks = sorted({t.track for t in today})
        groups = [(track, [t for t in today if t.track == track]) for track in tracks]
        if len(tracks) > 1:
            groups.append(("all", today))
        for track, mine in groups:
            alone = [float(t.completion_s) for t in mine if t.condition == "nohelp" and t.completion_s is not None]
            for cond in CONDITIONS:
                runs = [t for t in mine if t.condition == cond]
                if runs:
                    rows.append(_row(track, day, cond, runs, alone=alone, protocol=protocol))
    return rows


def read_trials(manifests: Sequence[str | Path]) -> list[Session]:
    """The sessions naming a ``condition`` in ``manifests`` (a session id may appear in one manifest only)."""
    seen: dict[str, Path] = {}
    trials: list[Session] = []
    for manifest in map(Path, manifests):
        for s in read_sessions(manifest):
            if s.id in seen:
                raise DataError(
                    f"session {s.id!r} is also in {seen[s.id]}",
                    path=manifest,
                    fix="pass each trial's sessions.yaml once (the closed loop's holds every test condition)",
                )
            seen[s.id] = manifest
            if s.condition is not None:
                trials.append(s)
    if not trials:
        raise DataError(
            "no trials: no session names a condition",
            path=manifests[0] if manifests else None,
            fix="give each evaluated trial condition: nohelp | human | policy in sessions.yaml",
        )
    return trials


def trials_table(manifests: Sequence[str | Path], protocol: Protocol) -> TrialsTable:
    """Table II from the trials of ``manifests``, each measured from its log as ``protocol`` says::

        from ladpipe.protocol import load_protocol
        from ladpipe.trials import trials_table
        table = trials_table(["data/closed_loop/sessions.yaml"], load_protocol("generalisation-2019"))
        for row in table.rows:
            print(row["track"], row["condition"], row["completion_s_mean"], row["improvement"])
    """
    figures = [measure_trial(s, protocol) for s in read_trials(manifests)]
    return TrialsTable(protocol.name, figures, _rows(figures, protocol))


def cross_check(table: TrialsTable, manifests: Sequence[str | Path]) -> dict[str, Any] | None:
    """The log-derived completion times against the simulator's ``sim: completion_s`` where a trial has it:
    ``{"n": trials compared, "max_abs_diff_s": ...}``; ``None`` where no trial has simulator truth."""
    truth = {s.id: s.extra.get("sim", {}).get("completion_s") for s in read_trials(manifests)}
    diffs = [
        abs(float(t.completion_s) - float(truth[t.session]))
        for t in table.trials
        if t.completion_s is not None and truth.get(t.session) is not None
    ]
    return {"n": len(diffs), "max_abs_diff_s": max(diffs)} if diffs else None
