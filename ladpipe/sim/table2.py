"""The simulator's own Table II: track completion times per condition from a simulated ``sessions.yaml``'s truth.

The report's Table II comes from the trials' logs (:mod:`ladpipe.trials`), as a lab's own would; this summary of
the simulator's ground truth is what those log-derived figures are checked against.

:func:`table2` reads the ``sim:`` truth of each test session (``condition`` nohelp / demonstrator / policy,
``completion_s``, ``safety_stops``, ``collisions``, ``fallbacks``) and returns one row per track, plus an
``all`` row pooling both tracks, as flat dicts (Markdown-, JSON- and DVC-friendly):

- ``<cond>_n`` runs, ``<cond>_finished`` of them finished, ``<cond>_mean_s`` and ``<cond>_std_s`` (sample std,
  ``ddof=1``; 0 for one run) of the finished runs' completion times, ``<cond>_times_s`` the times, in run order;
- ``improvement_demonstrator`` and ``improvement_policy``: ``1 - mean(cond) / mean(nohelp)`` (the paper's
  "improvement due to help"; positive is faster), ``None`` without both means;
- ``<cond>_safety_stops``, ``<cond>_collisions``: totals over the runs; ``policy_fallbacks`` and
  ``policy_help_ticks``: ticks with help pressed on which the runtime fell back, of all such ticks;
- ``policy``: ``name@version`` of the artifact(s) used.

A condition that was not simulated has ``n`` 0 and ``None`` statistics.

:func:`lap_table` is the 2016 one-shot protocol's equivalent: the same columns with one row per lap (key
``lap``) of the test sessions, every condition's runs of that lap together.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from ladpipe.errors import DataError
from ladpipe.sessions import Session, read_sessions
from ladpipe.sim.experiment import CONDITIONS

__all__ = ["lap_table", "table2"]


def _condition(s: Session) -> str:
    cond = s.extra.get("sim", {}).get("condition")
    if cond in CONDITIONS:
        return str(cond)
    return {"none": "nohelp", "policy": "policy"}.get(s.demonstrator, "demonstrator")


def _stats(times: list[float]) -> tuple[float | None, float | None]:
    if not times:
        return None, None
    mean = sum(times) / len(times)
    if len(times) == 1:
        return mean, 0.0
    return mean, math.sqrt(sum((t - mean) ** 2 for t in times) / (len(times) - 1))


def _row(track: str, runs: list[Session]) -> dict[str, Any]:
    row: dict[str, Any] = {"track": track}
    for cond in CONDITIONS:
        mine = [s for s in runs if _condition(s) == cond]
        truths = [s.extra.get("sim", {}) for s in mine]
        times = [float(t["completion_s"]) for t in truths if t.get("completion_s") is not None]
        mean, std = _stats(times)
        row.update(
            {
                f"{cond}_n": len(mine),
                f"{cond}_finished": len(times),
                f"{cond}_mean_s": mean,
                f"{cond}_std_s": std,
                f"{cond}_times_s": times,
                f"{cond}_safety_stops": sum(int(t.get("safety_stops", 0)) for t in truths) if mine else None,
                f"{cond}_collisions": sum(int(t.get("collisions", 0)) for t in truths) if mine else None,
            }
        )
    base = row["nohelp_mean_s"]
    for cond in ("demonstrator", "policy"):
        mean = row[f"{cond}_mean_s"]
        row[f"improvement_{cond}"] = None if base is None or mean is None else 1.0 - mean / base
    policy_truths = [s.extra.get("sim", {}) for s in runs if _condition(s) == "policy"]
    row["policy_fallbacks"] = sum(int(t.get("fallbacks", 0)) for t in policy_truths) if policy_truths else None
    row["policy_help_ticks"] = sum(int(t.get("policy_help_ticks", 0)) for t in policy_truths) if policy_truths else None
    names = sorted({f"{t['policy']['name']}@{t['policy']['version']}" for t in policy_truths if "policy" in t})
    row["policy"] = ", ".join(names) or None
    return row


def _tests(sessions_yaml: Path) -> list[Session]:
    tests = [s for s in read_sessions(Path(sessions_yaml)) if s.role == "test" and s.track is not None]
    if not tests:
        raise DataError(
            "no test sessions with a track",
            path=sessions_yaml,
            fix="simulate the test tracks (ladpipe simulate, or --tests-only)",
        )
    return tests


def lap_table(sessions_yaml: Path) -> list[dict[str, Any]]:
    """One row per test lap (sessions with a ``lap`` key, ascending), as :func:`table2`'s rows with ``lap``
    in place of ``track``."""
    tests = [s for s in _tests(sessions_yaml) if s.lap is not None]
    if not tests:
        raise DataError("no test sessions with a lap", path=sessions_yaml,
                        fix="simulate the one-shot protocol (ladpipe simulate --protocol one-shot-2016)")
    rows = []
    for lap in sorted({int(s.lap) for s in tests if s.lap is not None}):
        mine = [s for s in tests if s.lap == lap]
        tracks = ", ".join(sorted({str(s.track) for s in mine}))
        rows.append({"lap": lap, **_row(tracks, mine)})
    return rows


def table2(sessions_yaml: Path) -> list[dict[str, Any]]:
    """Table II rows (one per track, then ``all``) from the test sessions of ``sessions_yaml``."""
    tests = _tests(sessions_yaml)
    tracks = sorted({str(s.track) for s in tests})
    rows = [_row(t, [s for s in tests if s.track == t]) for t in tracks]
    return [*rows, _row("all", tests)] if len(tracks) > 1 else rows
