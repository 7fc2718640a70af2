"""The experiment (Table II design): which sessions to simulate, and writing logs, PNGs and sessions.yaml.

The default plan is practice on A, training on A and B, then both tracks of C with the demonstrator's help
and without (``test-C-track1-help`` ...). ``repeats`` > 1 drives every test session again with fresh noise
(``...-r2``, ``...-r3``: same driver, course and goals; the original sessions are unchanged), and ``policy``
adds ``test-C-<track>-policy[-rN]`` sessions in which the learned policy assists through ``ladpipe.runtime``.
A policy session shares its random streams with the no-help session of the same track and repeat, so a
policy that never changes the driver's command reproduces the no-help run exactly.
"""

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
from ladpipe.sim.one_shot import lap_role, one_shot_config, plan_laps, run_lap
from ladpipe.sim.plot import plot_session
from ladpipe.sim.policy import PolicyAssistant, artifact_info
from ladpipe.sim.ros import iter_messages, topics_for
from ladpipe.sim.scanner import ScannerArray
from ladpipe.sim.writers import FORMATS, log_name, write_log

__all__ = ["CONDITIONS", "PROTOCOLS", "PlannedSession", "plan_one_shot", "plan_sessions", "simulate_experiment"]

#: The experiments the simulator runs, by protocol name; ``one-shot-2016-literal`` is the same experiment synced
#: with the paper's same-tick pairing.
PROTOCOLS = ("generalisation-2019", "one-shot-2016", "one-shot-2016-literal")
#: Who helps in a session: nobody, the (simulated) human demonstrator, or the learned policy.
CONDITIONS = ("nohelp", "demonstrator", "policy")


@dataclasses.dataclass(frozen=True)
class PlannedSession:
    spec: SessionSpec
    role: str
    track: str | None
    lap: int | None
    condition: str = "demonstrator"


def plan_sessions(
    minutes: float, seed: int, cfg: SimConfig, *, repeats: int = 1, policy: bool = False
) -> list[PlannedSession]:
    """Practice on A, ``minutes`` on A and on B, both tracks of C with and without help, then the repeats
    and the policy sessions (see the module docstring)."""
    base = _base_plan(minutes, seed, cfg)
    tests = [p for p in base if p.role == "test"]
    extra: list[PlannedSession] = []
    for r in range(1, repeats):
        for p in tests:
            spec = dataclasses.replace(p.spec, id=f"{p.spec.id}-r{r + 1}", repeat=r)
            extra.append(dataclasses.replace(p, spec=spec, lap=2 * r + (p.lap or 0)))
    if policy:
        nohelp = {p.track: p for p in tests if p.condition == "nohelp"}
        for r in range(repeats):
            for track, p in nohelp.items():
                sid = f"test-C-{track}-policy" + (f"-r{r + 1}" if r else "")
                spec = dataclasses.replace(p.spec, id=sid, help_allowed=True, repeat=r)
                extra.append(PlannedSession(spec, "test", track, 2 * repeats + r + 1, "policy"))
    t_ns = base[-1].spec.start_ns + round((base[-1].spec.duration_s + cfg.clock.session_gap_s) * 1e9)
    for i, p in enumerate(extra):
        extra[i] = dataclasses.replace(p, spec=dataclasses.replace(p.spec, start_ns=t_ns))
        t_ns += round((p.spec.duration_s + cfg.clock.session_gap_s) * 1e9)
    return [*base, *extra]


def plan_one_shot(seed: int, cfg: SimConfig, *, repeats: int = 1, policy: bool = False) -> list[PlannedSession]:
    """The 12 laps of the 2016 protocol (``cfg`` as from ``one_shot_config``), then each test lap again
    ``repeats - 1`` times (``lap-05-r2`` ...), then with ``policy`` per test lap and repeat a lap with the
    assistant's device released (``lap-05-nohelp[-rN]``) and one with the policy on it (``lap-05-policy[-rN]``).
    Every run of a lap keeps its ``lap`` number; a repeat's runs share the driver's random streams."""
    base = [PlannedSession(s, lap_role(s.index + 1), "loop", s.index + 1) for s in plan_laps(seed, cfg)]
    tests = [p for p in base if p.role == "test"]
    extra: list[PlannedSession] = []
    for r in range(1, repeats):
        extra += [dataclasses.replace(p, spec=dataclasses.replace(p.spec, id=f"{p.spec.id}-r{r + 1}", repeat=r))
                  for p in tests]
    if policy:
        for r in range(repeats):
            for p in tests:
                for cond in ("nohelp", "policy"):
                    sid = f"{p.spec.id}-{cond}" + (f"-r{r + 1}" if r else "")
                    spec = dataclasses.replace(p.spec, id=sid, repeat=r)
                    extra.append(dataclasses.replace(p, spec=spec, condition=cond))
    t_ns = base[-1].spec.start_ns + round((base[-1].spec.duration_s + cfg.clock.session_gap_s) * 1e9)
    for i, p in enumerate(extra):
        extra[i] = dataclasses.replace(p, spec=dataclasses.replace(p.spec, start_ns=t_ns))
        t_ns += round((p.spec.duration_s + cfg.clock.session_gap_s) * 1e9)
    return [*base, *extra]


def _base_plan(minutes: float, seed: int, cfg: SimConfig) -> list[PlannedSession]:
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
        condition = "demonstrator" if helped else "nohelp"
        out.append(PlannedSession(spec, role, track_, lap_, condition))
        t_ns += round((dur + cfg.clock.session_gap_s) * 1e9)
    return out


def _check_args(  # noqa: PLR0917 (mirrors simulate_experiment)
    out_dir: Path,
    minutes: float,
    fmt: str,
    protocol: str,
    policy: Path | None,
    noise: float | None,
    repeats: int | None,
) -> None:
    if fmt not in FORMATS:
        raise UsageError(f"unknown log format {fmt!r}", fix=f"use --format {' | '.join(FORMATS)}")
    if not (isinstance(minutes, int | float) and math.isfinite(minutes) and minutes > 0):
        raise UsageError(f"--minutes must be a positive number, got {minutes!r}", fix="e.g. --minutes 10")
    if noise is not None and not (math.isfinite(noise) and noise >= 0):
        raise UsageError(f"--noise must be a non-negative number, got {noise!r}", fix="e.g. --noise 0.05")
    if protocol not in PROTOCOLS:
        raise UsageError(f"unknown protocol {protocol!r}", fix=f"use one of {', '.join(PROTOCOLS)}")
    if repeats is not None and not (isinstance(repeats, int) and repeats >= 1):
        raise UsageError(f"--repeats must be a positive whole number, got {repeats!r}", fix="e.g. --repeats 3")
    if policy is not None and not Path(policy).is_dir():
        raise UsageError(
            "no policy artifact folder here",
            path=policy,
            fix="pass the folder with manifest.json (e.g. models/assist-policy)",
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
    if "policy" in truth:
        meta.update({f"policy_{k}": str(v) for k, v in truth["policy"].items()})
    return meta


def simulate_experiment(
    out_dir: str | Path,
    *,
    minutes: float = 10.0,
    seed: int = 0,
    fmt: str = "mcap",
    protocol: str = "generalisation-2019",
    policy: str | Path | None = None,
    noise: float | None = None,
    plots: bool = True,
    config: SimConfig | None = None,
    sessions: list[str] | None = None,
    repeats: int | None = None,
    tests_only: bool = False,
) -> Path:
    """Simulate the experiment into ``out_dir``: one log per session, a PNG each, and ``sessions.yaml``.

    ``protocol``: ``generalisation-2019`` (the default plan) or ``one-shot-2016`` (12 laps under shared
    control, see ``ladpipe.sim.one_shot`` and :func:`plan_one_shot`; ``minutes`` does not apply).
    ``policy``: an artifact folder; adds the policy sessions (the policy assists through ``ladpipe.runtime``;
    under one-shot-2016 it takes the assistant's device in the haptic negotiation, and no-help laps are added).
    ``repeats``: runs of each test session per condition (default 1, or ``config.policy.repeats`` with a
    policy). ``tests_only``: only the test sessions (identical to those of the full run). ``config`` overrides
    the simulator constants; ``sessions`` restricts the run to those session ids (tests). Returns the path of
    ``sessions.yaml``::

        from ladpipe.sim import simulate_experiment
        manifest = simulate_experiment("data/raw", minutes=2, seed=0, fmt="bag")
        print(manifest.read_text())
    """
    out_dir = Path(out_dir)
    policy = None if policy is None else Path(policy)
    _check_args(out_dir, minutes, fmt, protocol, policy, noise, repeats)
    cfg = config or SimConfig()
    if noise is not None:
        cfg = dataclasses.replace(cfg, demonstrator=dataclasses.replace(cfg.demonstrator, noise_std=float(noise)))
    n_rep = repeats if repeats is not None else (cfg.policy.repeats if policy is not None else 1)
    one_shot = protocol.startswith("one-shot-2016")
    if one_shot:
        cfg = one_shot_config(cfg)
        planned = plan_one_shot(seed, cfg, repeats=n_rep, policy=policy is not None)
    else:
        planned = plan_sessions(minutes, seed, cfg, repeats=n_rep, policy=policy is not None)
    if tests_only:
        planned = [p for p in planned if p.role == "test"]
    onboard: PolicyAssistant | None = None
    if policy is not None:
        scanners = ScannerArray(cfg.scanner, cfg.chair)
        topics = [f"/scan_{name}" for name in scanners.names]
        onboard = PolicyAssistant.load(Path(policy), topics, scanners.geometries(), cfg.policy)
        trained_for = str(onboard.policy.manifest["protocol"]["name"])
        if trained_for != protocol:
            raise UsageError(
                f"the policy was trained on the {trained_for} protocol, not {protocol}",
                path=policy,
                fix=f"pass --protocol {trained_for}, or train an artifact on {protocol}",
            )
    if sessions is not None:
        unknown = sorted(set(sessions) - {p.spec.id for p in planned})
        if unknown:
            raise UsageError(f"unknown sessions {unknown}", fix=f"known: {[p.spec.id for p in planned]}")
        planned = [p for p in planned if p.spec.id in sessions]
    manifest: list[Session] = []
    for p in planned:
        course = load_course(p.spec.course)
        driven_by = onboard if p.condition == "policy" else None
        trace: Trace = (
            run_lap(p.spec, cfg, condition=p.condition, onboard=driven_by)
            if one_shot
            else run_session(p.spec, course, cfg, onboard=driven_by)
        )
        log = out_dir / log_name(p.spec.id, fmt)
        truth = dict(trace.truth, course=p.spec.course, format=fmt, condition=p.condition)
        if driven_by is not None:
            truth["policy"] = artifact_info(driven_by.policy)
        write_log(log, fmt, topics_for(trace), iter_messages(trace, cfg), _metadata(p.spec.id, p.spec.course, truth))
        if plots:
            plot_session(trace, course, out_dir / f"{p.spec.id}.png")
        manifest.append(
            Session(
                id=p.spec.id,
                log=log.resolve(),
                course=p.spec.course,
                day=cfg.plan.day,
                driver=cfg.plan.driver,
                demonstrator={"nohelp": "none", "policy": "policy"}.get(p.condition, cfg.plan.demonstrator),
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
