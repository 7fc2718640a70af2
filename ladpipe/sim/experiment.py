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
import multiprocessing
import os
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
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
from ladpipe.sim.reaction import wander_problem
from ladpipe.sim.ros import iter_messages, topics_for
from ladpipe.sim.scanner import ScannerArray
from ladpipe.sim.writers import FORMATS, log_name, write_log

__all__ = ["CONDITIONS", "PROTOCOLS", "PlannedSession", "plan_one_shot", "plan_sessions", "simulate_experiment"]

#: The experiments the simulator runs, by protocol name; ``one-shot-2016-literal`` is the same experiment synced
#: with the paper's same-tick pairing.
PROTOCOLS = ("generalisation-2019", "one-shot-2016", "one-shot-2016-literal")
#: Who helps in a session: nobody, the (simulated) human demonstrator, or the learned policy.
CONDITIONS = ("nohelp", "demonstrator", "policy")
#: A test session's ``condition`` in sessions.yaml (``ladpipe.sessions.CONDITIONS``), by who helps.
TRIAL_CONDITIONS = {"nohelp": "nohelp", "demonstrator": "human", "policy": "policy"}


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
    jobs: int,
    delay_swing: float | None = None,
    mean_delay: float = 0.0,
) -> None:
    if fmt not in FORMATS:
        raise UsageError(f"unknown log format {fmt!r}", fix=f"use --format {' | '.join(FORMATS)}")
    if not (isinstance(minutes, int | float) and math.isfinite(minutes) and minutes > 0):
        raise UsageError(f"--minutes must be a positive number, got {minutes!r}", fix="e.g. --minutes 10")
    if noise is not None and not (math.isfinite(noise) and noise >= 0):
        raise UsageError(f"--noise must be a non-negative number, got {noise!r}", fix="e.g. --noise 0.05")
    if delay_swing is not None and delay_swing != 0:  # 0: steady, whatever the delay
        problem = wander_problem(mean_delay, delay_swing)
        if problem:
            raise UsageError(problem, fix="e.g. --delay-swing 0.1")
    if protocol not in PROTOCOLS:
        raise UsageError(f"unknown protocol {protocol!r}", fix=f"use one of {', '.join(PROTOCOLS)}")
    if repeats is not None and not (isinstance(repeats, int) and repeats >= 1):
        raise UsageError(f"--repeats must be a positive whole number, got {repeats!r}", fix="e.g. --repeats 3")
    if not (isinstance(jobs, int) and jobs >= 1):
        raise UsageError(f"--jobs must be a positive whole number, got {jobs!r}", fix="e.g. --jobs 2")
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
    delay_swing: float | None = None,
    plots: bool = True,
    config: SimConfig | None = None,
    sessions: list[str] | None = None,
    repeats: int | None = None,
    tests_only: bool = False,
    jobs: int = 1,
) -> Path:
    """Simulate the experiment into ``out_dir``: one log per session, a PNG each, and ``sessions.yaml``.

    ``protocol``: ``generalisation-2019`` (the default plan) or ``one-shot-2016`` (12 laps under shared
    control, see ``ladpipe.sim.one_shot`` and :func:`plan_one_shot`; ``minutes`` does not apply).
    ``policy``: an artifact folder; adds the policy sessions (the policy assists through ``ladpipe.runtime``;
    under one-shot-2016 it takes the assistant's device in the haptic negotiation, and no-help laps are added).
    ``repeats``: runs of each test session per condition (default 1, or ``config.policy.repeats`` with a
    policy). ``delay_swing``: the demonstrator's reaction delay wanders up to this many seconds either side of
    its mean within each session (``ladpipe.sim.reaction``; sessions.yaml records it). ``tests_only``: only
    the test sessions (identical to those of the full run). ``config`` overrides
    the simulator constants; ``sessions`` restricts the run to those session ids (tests). ``jobs``: sessions
    simulated at once, each in its own single-threaded worker process; the files are the same whatever the
    number, since a session's random streams come from its own spec (see :func:`_run_all`). Returns the path
    of ``sessions.yaml``::

        from ladpipe.sim import simulate_experiment
        manifest = simulate_experiment("data/raw", minutes=2, seed=0, fmt="bag")
        print(manifest.read_text())
    """
    out_dir = Path(out_dir)
    policy = None if policy is None else Path(policy)
    cfg = config or SimConfig()
    _check_args(out_dir, minutes, fmt, protocol, policy, noise, repeats, jobs, delay_swing, cfg.demonstrator.delay)
    if noise is not None:
        cfg = dataclasses.replace(cfg, demonstrator=dataclasses.replace(cfg.demonstrator, noise_std=float(noise)))
    if delay_swing is not None:
        swing = dataclasses.replace(cfg.demonstrator, delay_swing=float(delay_swing))
        cfg = dataclasses.replace(cfg, demonstrator=swing)
    n_rep = repeats if repeats is not None else (cfg.policy.repeats if policy is not None else 1)
    one_shot = protocol.startswith("one-shot-2016")
    if one_shot:
        cfg = one_shot_config(cfg)
        planned = plan_one_shot(seed, cfg, repeats=n_rep, policy=policy is not None)
    else:
        planned = plan_sessions(minutes, seed, cfg, repeats=n_rep, policy=policy is not None)
    if tests_only:
        planned = [p for p in planned if p.role == "test"]
    onboard = None if policy is None else _load_onboard(policy, cfg, protocol)
    if sessions is not None:
        unknown = sorted(set(sessions) - {p.spec.id for p in planned})
        if unknown:
            raise UsageError(f"unknown sessions {unknown}", fix=f"known: {[p.spec.id for p in planned]}")
        planned = [p for p in planned if p.spec.id in sessions]
    job = _Job(out_dir, cfg, fmt, protocol, one_shot, plots, policy)
    manifest = _run_all(job, planned, onboard, jobs)
    dest = out_dir / "sessions.yaml"
    write_sessions(dest, manifest)
    dest.chmod(0o644)
    return dest


@dataclasses.dataclass(frozen=True)
class _Job:
    """What every session of one run shares: where and how to write it, and the policy artifact's folder."""

    out_dir: Path
    cfg: SimConfig
    fmt: str
    protocol: str
    one_shot: bool
    plots: bool
    policy: Path | None


def _load_onboard(policy: Path, cfg: SimConfig, protocol: str) -> PolicyAssistant:
    """The verified artifact as the chair's on-board assistant; refused if trained on another protocol."""
    scanners = ScannerArray(cfg.scanner, cfg.chair)
    topics = [f"/scan_{name}" for name in scanners.names]
    onboard = PolicyAssistant.load(policy, topics, scanners.geometries(), cfg.policy)
    trained_for = str(onboard.policy.manifest["protocol"]["name"])
    if trained_for != protocol:
        raise UsageError(
            f"the policy was trained on the {trained_for} protocol, not {protocol}",
            path=policy,
            fix=f"pass --protocol {trained_for}, or train an artifact on {protocol}",
        )
    return onboard


def _simulate_one(job: _Job, p: PlannedSession, onboard: PolicyAssistant | None) -> Session:
    """Simulate one planned session, write its log (and PNG), and return its manifest entry."""
    cfg, fmt = job.cfg, job.fmt
    course = load_course(p.spec.course)
    driven_by = onboard if p.condition == "policy" else None
    trace: Trace = (
        run_lap(p.spec, cfg, condition=p.condition, onboard=driven_by)
        if job.one_shot
        else run_session(p.spec, course, cfg, onboard=driven_by)
    )
    log = job.out_dir / log_name(p.spec.id, fmt)
    truth = dict(trace.truth, course=p.spec.course, format=fmt, condition=p.condition)
    if driven_by is not None:
        truth["policy"] = artifact_info(driven_by.policy)
    write_log(log, fmt, topics_for(trace), iter_messages(trace, cfg), _metadata(p.spec.id, p.spec.course, truth))
    if job.plots:
        plot_session(trace, course, job.out_dir / f"{p.spec.id}.png")
    return Session(
        id=p.spec.id,
        log=log.resolve(),
        course=p.spec.course,
        day=cfg.plan.day,
        driver=cfg.plan.driver,
        demonstrator={"nohelp": "none", "policy": "policy"}.get(p.condition, cfg.plan.demonstrator),
        role=p.role,
        track=p.track,
        lap=p.lap,
        extra={"condition": TRIAL_CONDITIONS[p.condition], "sim": truth} if p.role == "test" else {"sim": truth},
    )


def _run_all(job: _Job, planned: list[PlannedSession], onboard: PolicyAssistant | None, jobs: int) -> list[Session]:
    """Every planned session's manifest entry, in plan order, simulated ``jobs`` at a time.

    Nothing passes from one session to the next: its random streams are seeded from its own spec
    (``engine._seed_entropy``), its clock start is in the plan, the course caches are pure, and the on-board
    policy answers each tick from that tick's view alone. So a worker process per session gives the same
    files as one loop. Workers are started fresh (``spawn``: no copy of the caller's threads) and limit
    every BLAS pool to one thread, as :mod:`ladpipe.runtime` runs on the chair, so two workers fill two cores
    without oversubscribing them; each loads the artifact once. The longest sessions go first so the last
    to finish is a short one. An error in a worker (a ``LadpipeError`` keeps its one line) is raised here
    after the sessions already running have finished writing; the rest are not started.
    """
    if jobs == 1 or len(planned) < 2:
        return [_simulate_one(job, p, onboard) for p in planned]
    order = sorted(range(len(planned)), key=lambda i: -planned[i].spec.duration_s)
    ctx = multiprocessing.get_context("spawn")
    workers = min(jobs, len(planned))
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker, initargs=(job,)) as pool:
        futures = {i: pool.submit(_run_in_worker, planned[i]) for i in order}
        wait(futures.values(), return_when=FIRST_EXCEPTION)
        pool.shutdown(cancel_futures=True)  # after an error nothing more starts; the running ones finish
    futures_in_plan_order = [futures[i] for i in range(len(planned))]
    errors = [e for f in futures_in_plan_order if not f.cancelled() and (e := f.exception()) is not None]
    if errors:
        err = next((e for e in errors if not isinstance(e, BrokenProcessPool)), errors[0])
        if isinstance(err, BrokenProcessPool):
            raise UsageError(
                "a simulation worker process died (killed, or out of memory)", fix="rerun with --jobs 1"
            ) from err
        raise err
    return [f.result() for f in futures_in_plan_order]


#: A worker process's run and its loaded artifact, set once by :func:`_init_worker`.
_WORKER: dict[str, Any] = {}


def _init_worker(job: _Job) -> None:
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)  # numpy's BLAS pools, for the life of the worker
    _WORKER["job"] = job
    _WORKER["onboard"] = None if job.policy is None else _load_onboard(job.policy, job.cfg, job.protocol)


def _run_in_worker(p: PlannedSession) -> Session:
    return _simulate_one(_WORKER["job"], p, _WORKER["onboard"])
