"""The experiment (Table II design): which sessions to simulate, and writing logs, PNGs and sessions.yaml."""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any

from ladpipe.errors import UsageError
from ladpipe.sessions import Session, write_sessions
from ladpipe.sim.config import SimConfig
from ladpipe.sim.course import load_course
from ladpipe.sim.engine import SessionSpec, Trace, run_session
from ladpipe.sim.plot import plot_session
from ladpipe.sim.ros import iter_messages, topics_for
from ladpipe.sim.writers import FORMATS, log_name, write_log

__all__ = ["PROTOCOLS", "plan_sessions", "simulate_experiment"]

PROTOCOLS = ("generalisation-2019", "one-shot-2016")


@dataclasses.dataclass(frozen=True)
class PlannedSession:
    spec: SessionSpec
    role: str
    track: str | None
    lap: int | None


def plan_sessions(minutes: float, seed: int, cfg: SimConfig) -> list[PlannedSession]:
    """Practice on A, ``minutes`` on A and on B, then both tracks of C with and without help."""
    plan = cfg.plan
    course_c = load_course("C")
    practice_s = 60.0 * min(plan.practice_max_min, plan.practice_fraction * minutes)
    rows: list[tuple[str, str, float, tuple[int, ...] | None, bool, str, str | None, int | None]] = [
        ("practice-A", "A", practice_s, None, True, "practice", None, None),
        ("train-A", "A", 60.0 * minutes, None, True, "train", None, None),
        ("train-B", "B", 60.0 * minutes, None, True, "train", None, None),
    ]
    for track, order in (("track1", (True, False)), ("track2", (False, True))):
        for lap, helped in enumerate(order, start=1):
            sid: str = f"test-C-{track}-{'help' if helped else 'nohelp'}"
            rows.append((sid, "C", plan.track_timeout_s, course_c.tracks[track], helped, "test", track, lap))
    out: list[PlannedSession] = []
    t_ns = cfg.clock.start_ns
    for i, (sid, course, dur, goals, helped, role, track_, lap_) in enumerate(rows):
        spec = SessionSpec(
            id=sid,
            course=course,
            duration_s=dur,
            goals=goals,
            help_allowed=helped,
            start_ns=t_ns,
            seed=seed,
            index=i,
        )
        out.append(PlannedSession(spec, role, track_, lap_))
        t_ns += round((dur + cfg.clock.session_gap_s) * 1e9)
    return out


def _check_args(  # noqa: PLR0917 (mirrors simulate_experiment)
    out_dir: Path, minutes: float, fmt: str, protocol: str, policy: Path | None, noise: float | None
) -> None:
    if fmt not in FORMATS:
        raise UsageError(f"unknown log format {fmt!r}", fix=f"use --format {' | '.join(FORMATS)}")
    if not (isinstance(minutes, int | float) and math.isfinite(minutes) and minutes > 0):
        raise UsageError(f"--minutes must be a positive number, got {minutes!r}", fix="e.g. --minutes 10")
    if noise is not None and not (math.isfinite(noise) and noise >= 0):
        raise UsageError(f"--noise must be a non-negative number, got {noise!r}", fix="e.g. --noise 0.05")
    if protocol == "one-shot-2016":
        raise UsageError(
            "the one-shot-2016 experiment is not simulated yet", fix="use --protocol generalisation-2019"
        )
    if protocol not in PROTOCOLS:
        raise UsageError(f"unknown protocol {protocol!r}", fix=f"use one of {', '.join(PROTOCOLS)}")
    if policy is not None:
        raise UsageError(
            "driving the test tracks with a learned policy is not supported yet",
            path=policy,
            fix="leave out --policy; the demonstrator assists",
        )
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        probe = out_dir / f".ladpipe-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise UsageError(
            f"cannot write to the output folder ({err.strerror or err})",
            path=out_dir,
            fix="choose a writable folder",
        ) from err


def _metadata(sid: str, course: str, truth: dict[str, Any]) -> dict[str, str]:
    meta = {k: json.dumps(v) for k, v in sorted(truth.items())}
    meta.update(session=sid, course=course, truth=json.dumps(truth, sort_keys=True))
    return meta


def simulate_experiment(
    out_dir: Path,
    *,
    minutes: float = 10.0,
    seed: int = 0,
    fmt: str = "mcap",
    protocol: str = "generalisation-2019",
    policy: Path | None = None,
    noise: float | None = None,
    plots: bool = True,
    config: SimConfig | None = None,
    sessions: list[str] | None = None,
) -> Path:
    """Simulate the experiment into ``out_dir``: one log per session, a PNG each, and ``sessions.yaml``.

    ``config`` overrides the simulator constants; ``sessions`` restricts the run to those session ids (tests).
    Returns the path of ``sessions.yaml``.
    """
    out_dir = Path(out_dir)
    _check_args(out_dir, minutes, fmt, protocol, policy, noise)
    cfg = config or SimConfig()
    if noise is not None:
        cfg = dataclasses.replace(
            cfg, demonstrator=dataclasses.replace(cfg.demonstrator, noise_std=float(noise))
        )
    planned = plan_sessions(minutes, seed, cfg)
    if sessions is not None:
        unknown = sorted(set(sessions) - {p.spec.id for p in planned})
        if unknown:
            raise UsageError(f"unknown sessions {unknown}", fix=f"known: {[p.spec.id for p in planned]}")
        planned = [p for p in planned if p.spec.id in sessions]
    manifest: list[Session] = []
    for p in planned:
        course = load_course(p.spec.course)
        trace: Trace = run_session(p.spec, course, cfg)
        log = out_dir / log_name(p.spec.id, fmt)
        truth = dict(trace.truth, course=p.spec.course, format=fmt)
        write_log(
            log, fmt, topics_for(trace), iter_messages(trace, cfg), _metadata(p.spec.id, p.spec.course, truth)
        )
        if plots:
            plot_session(trace, course, out_dir / f"{p.spec.id}.png")
        manifest.append(
            Session(
                id=p.spec.id,
                log=log.resolve(),
                course=p.spec.course,
                day=cfg.plan.day,
                driver=cfg.plan.driver,
                demonstrator=cfg.plan.demonstrator if p.spec.help_allowed else "none",
                role=p.role,
                track=p.track,
                lap=p.lap,
                extra={"sim": truth},
            )
        )
    dest = out_dir / "sessions.yaml"
    write_sessions(dest, manifest)
    dest.chmod(0o644)
    return dest
