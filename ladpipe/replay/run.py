"""``ladpipe replay``: run a recorded session through a policy tick by tick at the grid rate, as the chair
would.

At each tick the policy sees the latest message received on each stream at or before the tick (nothing from the
future), with ages measured on the log clock: the artifact's sampling plan run by
``ladpipe.runtime.sampling.LiveSampler``, each role's columns read with the plan's field expressions (the ones
sync compiled), so a protocol's field mapping works on the chair too. Ticks start once every scanner and the
joystick have spoken. Scanner layouts come from the scans themselves and their mounts from ``/tf_static`` (the
manifest's geometry where the log lacks them, said in the summary). The log is read through
:class:`ladpipe.ingest.messages.LogMessages`: every message is the row ``ladpipe ingest`` writes for it, so replay
reads every log ingest reads, and decodes it the same way.
"""

from __future__ import annotations

import itertools
import time
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ladpipe.errors import DataError, FormatError, UsageError
from ladpipe.replay.record import Tick, write_annotated_mcap, write_ticks
from ladpipe.runtime.features import MAX_SCANNER_BEAMS
from ladpipe.runtime.held import HeldInputs
from ladpipe.runtime.observation import Observation, Prediction
from ladpipe.runtime.policy import AssistPolicy
from ladpipe.runtime.sampling import MAX_SILENCE_NS, latest_at_or_before

__all__ = ["observe_at", "reaction_delay", "replay_log"]


class _State(HeldInputs):
    """What replay holds besides the chair's inputs: every demonstrator command and every input's arrival
    times, to find afterwards the command that reacted to the inputs of each tick (a replay may look ahead;
    the chair never does)."""

    def __init__(self, policy: AssistPolicy) -> None:
        super().__init__(policy)
        #: Every demonstrator command received (log time, (lin, ang)).
        self.demo_t: list[int] = []
        self.demo: list[tuple[float, float]] = []
        #: Every input message's log time per input topic (scanners, gaze, joystick), to tell which commands
        #: reacted to the very messages the chair acted on.
        self.inputs = [*self.scan_topics, *(self.role_topic[r] for r in ("gaze", "user_cmd") if r in self.role_topic)]
        self.arrivals: dict[str, list[int]] = {topic: [] for topic in self.inputs}

    def update(self, topic: str, t_ns: int, msg: Any) -> None:
        if topic in self.arrivals:
            self.arrivals[topic].append(t_ns)
        if topic == self.role_topic.get("assist_cmd"):
            a = self.readers["assist_cmd"].read(msg)
            self.demo_t.append(t_ns)
            self.demo.append((a.get("assist_lin", float("nan")), a.get("assist_ang", float("nan"))))
        super().update(topic, t_ns, msg)

    def demonstrator(self, times: npt.NDArray[np.int64]) -> list[tuple[float, float] | None]:
        """The demonstrator's command at each of ``times`` by the plan's rule (the latest at or before, at most
        the stream's maximum age old, as sync takes the target at a tick), ``None`` where none is."""
        stream = self.plan.stream("assist_cmd")
        if stream is None or not self.demo_t:
            return [None] * len(times)
        idx, _ = latest_at_or_before(np.asarray(self.demo_t, dtype=np.int64), times, stream.max_age_ns)
        return [None if i < 0 else self.demo[i] for i in idx]

    def used(self, obs: Observation) -> tuple[int | None, ...]:
        """The log time of each input message ``obs`` holds, in :attr:`inputs` order (``None``: none)."""
        scans = [None if s is None else s.stamp_ns for s in obs.scans]
        extra = []
        if "gaze" in self.role_topic:
            extra.append(None if obs.gaze is None else obs.gaze.stamp_ns)
        if "user_cmd" in self.role_topic:
            extra.append(None if obs.user is None else obs.user.stamp_ns)
        return (*scans, *extra)

    def reaction(self, ticks: Sequence[int], used: Sequence[tuple[int | None, ...]],
                 delay_ns: int) -> list[tuple[tuple[float, float] | None, bool]]:
        """Per tick, the demonstrator's command in reaction to the inputs the chair acted on, and whether it
        reacted to exactly those: of the commands within the stream's maximum age of ``tick + delay``, the
        nearest ``tick + delay`` whose inputs (each input's latest message at or before the command's time minus
        the delay: the pairing training makes) are the very messages the chair held; where none is, the nearest
        ``tick + delay`` (the earlier on a tie)."""
        stream = self.plan.stream("assist_cmd")
        if stream is None or not self.demo_t:
            return [(None, False)] * len(ticks)
        t = np.asarray(self.demo_t, dtype=np.int64)
        arrivals = [np.asarray(self.arrivals[topic], dtype=np.int64) for topic in self.inputs]
        out: list[tuple[tuple[float, float] | None, bool]] = []
        for tick, stamps in zip(ticks, used, strict=True):
            due = tick + delay_ns
            lo = int(np.searchsorted(t, due - stream.max_age_ns, side="left"))
            hi = int(np.searchsorted(t, due + stream.max_age_ns, side="right"))
            best, key = None, None
            held = sum(stamp is not None for stamp in stamps)
            for i in range(lo, hi):
                seen_at = int(t[i]) - delay_ns
                same = 0
                for times, stamp in zip(arrivals, stamps, strict=True):
                    k = int(np.searchsorted(times, seen_at, side="right")) - 1
                    same += stamp is not None and k >= 0 and int(times[k]) == stamp
                score = (same == held, -abs(int(t[i]) - due), -int(t[i]))
                if key is None or score > key:
                    best, key = i, score
            exact = key is not None and key[0]
            out.append((None, False) if best is None else (self.demo[best], exact))
        return out


def reaction_delay(policy: AssistPolicy, demonstrator: str | None) -> tuple[str | None, int]:
    """Whose reactions a replayed log holds and that demonstrator's training delay (ns): the manifest's
    ``alignment.training.delay_ms`` (per demonstrator, or one figure). Without ``demonstrator`` the delay must
    be the same for every demonstrator training saw."""
    training = (policy.manifest.get("alignment") or {}).get("training") or {}
    delays = training.get("delay_ms")
    if isinstance(delays, dict):
        known = {str(k): float(v) for k, v in delays.items() if v is not None}
        if demonstrator is not None:
            if demonstrator not in known:
                raise UsageError(
                    f"demonstrator {demonstrator!r} is not one the policy was trained on "
                    f"({', '.join(known) or 'none'})",
                    path=policy.path,
                    fix="pass --demonstrator with a name from the manifest's alignment.training.delay_ms",
                )
            return demonstrator, round(known[demonstrator] * 1e6)
        if len(set(known.values())) > 1:
            listed = ", ".join(f"{k} ({v:g} ms)" for k, v in known.items())
            raise UsageError(
                f"the policy was trained on demonstrators with different delays: {listed}; whose reactions "
                "does this log hold?",
                path=policy.path,
                fix="pass --demonstrator NAME, or replay through the log's sessions.yaml entry",
            )
        if known:
            return (next(iter(known)) if len(known) == 1 else None), round(next(iter(known.values())) * 1e6)
        return demonstrator, 0
    if isinstance(delays, int | float) and not isinstance(delays, bool):
        return demonstrator, round(float(delays) * 1e6)
    return demonstrator, 0


#: The fields of a LaserScan that replay reads.
SCAN_FIELDS = ("header", "angle_min", "angle_increment", "range_min", "range_max", "ranges")


def _check_scanners(messages: Any, topics: list[str], log: Path) -> None:
    """One error where a scan topic's messages are no LaserScans or have more beams than a scanner gives
    (before any is read: a million-beam scan would take gigabytes once decoded)."""
    for topic in topics:
        fields = messages.fields(topic)
        if not fields:
            continue
        missing = [f for f in SCAN_FIELDS if f not in fields]
        if missing:
            raise FormatError(
                f"scan topic {topic} carries {messages.types.get(topic) or 'messages'} without "
                f"{', '.join(missing)}: not a sensor_msgs/msg/LaserScan",
                path=log,
                fix="replay a log whose scan topics are the artifact's LaserScan topics",
            )
        beams = messages.items_per_message(topic, "ranges")
        if beams > MAX_SCANNER_BEAMS:
            raise FormatError(
                f"scan topic {topic} has about {beams:.0f} beams per scan, more than the {MAX_SCANNER_BEAMS} "
                "a scanner gives",
                path=log,
                fix="check the scanner's driver; replay a log recorded with it configured",
            )


def _rmse(a: list[float], b: list[float]) -> float | None:
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2))) if a else None


def replay_log(
    artifact_dir: str | Path,
    log: str | Path,
    *,
    public_key: str | Path | None = None,
    trust: str | Path | None = None,
    allow_unsigned: bool = False,
    allow_rollback: bool = False,
    msg_dirs: Sequence[str | Path] | None = None,
    demonstrator: str | None = None,
    ticks_out: str | Path | None = None,
    mcap_out: str | Path | None = None,
) -> dict[str, Any]:
    """Replay ``log`` through the policy in ``artifact_dir`` (loaded as :meth:`AssistPolicy.load` does:
    signed by ``public_key`` or a key of the trust store, unless ``allow_unsigned``; not older than the chair
    accepted, unless ``allow_rollback``); returns a JSON-friendly summary. The log is read through
    :class:`ladpipe.ingest.messages.LogMessages`, so it is every log ``ladpipe ingest`` reads, decoded the same
    way (``msg_dirs``: custom ``.msg`` folders, as for ingest).

    The headline RMSE (``rmse``) compares what the chair does at tick ``t`` with what the demonstrator did in
    reaction to the inputs of ``t``. Training pairs each command sent at ``s`` with the inputs as of ``s - d``
    (``d`` the training delay of ``demonstrator``, :func:`reaction_delay`); the reference for ``t`` is, of the
    commands within the stream's maximum age of ``t + d``, the one whose inputs so paired are the very messages
    the chair acted on at ``t`` (:meth:`_State.reaction`), so it scores what the sweep scores. The latest
    command at or before ``t + d`` instead reacted to inputs up to a command period older than the chair's
    (a whole period wherever inputs arrive exactly at a tick and ``d`` is estimated a hair short).
    ``rmse_same_tick`` compares with the command at ``t`` itself (the latest at or before it).
    ``ticks_out``: every tick as Parquet; ``mcap_out``: the log's messages plus the policy's output
    (:mod:`ladpipe.replay.record`)::

        from ladpipe.replay import replay_log
        summary = replay_log("models/assist-policy", "data/raw/test-C-track2-help.mcap", public_key="lab.key.pub")
        print(summary["ticks"], summary["rmse"], summary["latency_ms"])
    """
    policy = AssistPolicy.load(
        Path(artifact_dir),
        public_key=None if public_key is None else Path(public_key),
        trust=None if trust is None else Path(trust),
        allow_unsigned=allow_unsigned,
        allow_rollback=allow_rollback,
    )
    _check_outputs(Path(log), Path(artifact_dir), ticks_out, mcap_out)
    who, delay_ns = reaction_delay(policy, demonstrator)
    state = _State(policy)
    seen: list[tuple[int, dict[str, int | None], Prediction, int, bool]] = []
    used: list[tuple[int | None, ...]] = []

    def tick(t_ns: int) -> None:
        obs = state.observation(t_ns)
        t0 = time.perf_counter_ns()
        pred = policy.predict(obs)
        latency = time.perf_counter_ns() - t0
        seen.append((t_ns, state.ages(obs), pred, latency, state.help(t_ns)))
        used.append(state.used(obs))

    log = Path(log)
    messages, silences = _walk(state, log, None, tick, msg_dirs)
    if not seen:
        raise DataError(
            f"no tick to replay: the log never carries all of the protocol's inputs ({', '.join(state.topics)})",
            path=log,
            fix="replay a log recorded with this protocol's topics",
        )
    times = np.array([s[0] for s in seen], dtype=np.int64)
    at_tick = state.demonstrator(times)
    in_reaction = state.reaction(times.tolist(), used, delay_ns)
    ticks = [Tick(*s, a, r, exact) for s, a, (r, exact) in zip(seen, at_tick, in_reaction, strict=True)]
    summary = _summary(policy, ticks)
    summary["reference"] = {
        "demonstrator": who,
        "delay_ms": delay_ns / 1e6,
        "rmse": "the chair's command at t against the demonstrator's in reaction to the inputs of t: the command "
        "near t + delay whose inputs as of its time minus the delay (the sweep's pairing) are the chair's at t; "
        "model: the policy's own output wherever its inputs were usable, as the sweep scores it; exact: that, on "
        "the ticks whose reference reacted to exactly the chair's inputs (elsewhere no command did, and the "
        "nearest in inputs stands in)",
        "rmse_same_tick": "against the demonstrator's command at t itself (the latest at or before t)",
    }
    summary["log"] = {"path": str(log), "complete": messages.complete, "warnings": list(messages.warnings),
                      "silences_skipped": silences}
    for topic, mount in state.mounts.items():
        if mount["source"] != "tf":
            mount["warning"] = (
                f"scanner {topic}: no transform from frame {mount['frame']!r} to {state.base!r} in "
                f"{' or '.join(state.tf_topics)}; "
                + ("used the artifact manifest's mount" if mount["source"] else "its scans were not used")
            )
    summary["mounts"] = dict(sorted(state.mounts.items()))
    if ticks_out is not None:
        summary["ticks_out"] = str(write_ticks(Path(ticks_out), policy.targets, ticks))
    if mcap_out is not None:
        summary["mcap_out"] = str(write_annotated_mcap(Path(mcap_out), log, ticks))
    return summary


def _check_outputs(log: Path, artifact: Path, *outs: str | Path | None) -> None:
    """Refuse an output file that is, or lies inside, the log or the artifact, or is named twice."""
    given = [Path(o) for o in outs if o is not None]
    if len(given) == 2 and given[0].resolve() == given[1].resolve():
        raise UsageError("--out and --mcap name the same file", path=given[0], fix="give each its own file")
    for out in given:
        where = out.resolve()
        for source in (log.resolve(), artifact.resolve()):
            if where == source or source in where.parents:
                raise UsageError(
                    f"the output would overwrite an input ({source})",
                    path=out,
                    fix="write the replay's output to a file of its own",
                )


def _walk(state: _State, log: Path, times: Sequence[int] | None, on_tick: Callable[[int], None],
          msg_dirs: Sequence[str | Path] | None) -> tuple[Any, int]:
    """Feed the log's messages to ``state`` in log-time order, calling ``on_tick`` at each tick (every grid
    period once every scanner and the joystick have spoken, or at each of the sorted ``times``) after every
    message at or before it; a log time more than :data:`MAX_SILENCE_NS` past the next grid tick restarts the
    grid there instead of ticking through the silence. Returns the finished :class:`LogMessages` (for
    ``complete`` and ``warnings``) and how many silences were skipped."""
    from ladpipe.ingest.messages import LogMessages  # the readers ingest uses (pyarrow): loaded only here

    if not log.exists():
        raise FormatError("log not found", path=log, fix="pass a .mcap, .bag, .db3 or ROS 2 bag folder")
    period = state.plan.period_ns
    given = iter(times) if times is not None else None
    next_tick: int | None = None if given is None else next(given, None)
    silences = 0
    with LogMessages(log, state.topics, msg_dirs=msg_dirs) as messages:
        _check_scanners(messages, state.scan_topics, log)
        for topic, t_ns, msg in messages:
            if given is None and next_tick is not None and t_ns - next_tick > MAX_SILENCE_NS:
                silences += 1  # a far-off log time: no ticks in between
                next_tick = (t_ns // period + 1) * period
            while next_tick is not None and next_tick < t_ns:  # a message at the tick's time is in it
                on_tick(next_tick)
                next_tick = next_tick + period if given is None else next(given, None)
            state.update(topic, t_ns, msg)
            if given is None and next_tick is None and state.ready():
                next_tick = (t_ns // period + 1) * period
        while given is not None and next_tick is not None:  # asked-for times after the last message
            on_tick(next_tick)
            next_tick = next(given, None)
    return messages, silences


def observe_at(policy: AssistPolicy, log: str | Path, times: Sequence[int],
               msg_dirs: Sequence[str | Path] | None = None) -> list[Observation]:
    """What the chair holds at each of ``times`` (sorted, ns on the log clock) replaying ``log``: the
    observation :meth:`AssistPolicy.predict` would get then. For comparing the chair's inputs with training's
    at the instants training sampled."""
    if any(b < a for a, b in itertools.pairwise(times)):
        raise ValueError("observe_at needs sorted times")
    state = _State(policy)
    out: list[Observation] = []
    _walk(state, Path(log), times, lambda t: out.append(state.observation(t)), msg_dirs)
    return out


def _errors(ticks: list[Tick], pick: Any, index: int) -> dict[str, Any]:
    """RMSEs of one target component against one reference (``pick``: the tick's reference): over every tick
    with a reference, the assisted ones, the help ones, the model's own output wherever it had one, and that
    output where the reference reacted to exactly the chair's inputs (``exact``: the sweep's pairing itself)."""
    sent: list[tuple[float, float]] = []
    on: list[tuple[float, float]] = []
    hp: list[tuple[float, float]] = []
    model: list[tuple[float, float]] = []
    exact: list[tuple[float, float]] = []
    target = ("assist_lin", "assist_ang")[index]
    for tk in ticks:
        ref = pick(tk)
        if ref is None:
            continue
        pair = (float(tk.prediction.as_array()[index]), float(ref[index]))
        sent.append(pair)
        if tk.prediction.assisted:
            on.append(pair)
        if tk.help:
            hp.append(pair)
        if tk.prediction.model is not None and target in tk.prediction.model:
            model.append((tk.prediction.model[target], float(ref[index])))
            if tk.exact:
                exact.append(model[-1])

    def r(pairs: list[tuple[float, float]]) -> float | None:
        return _rmse([a for a, _ in pairs], [b for _, b in pairs])

    return {
        "all": r(sent), "n": len(sent),
        "assisted": r(on), "n_assisted": len(on),
        "help": r(hp), "n_help": len(hp),
        "model": r(model), "n_model": len(model),
        "exact": r(exact), "n_exact": len(exact),
    }


def _summary(policy: AssistPolicy, ticks: list[Tick]) -> dict[str, Any]:
    preds = [tk.prediction for tk in ticks]
    reasons = Counter(p.fallback for p in preds if p.fallback is not None)
    angular = np.array([p.angular for p in preds]) if preds else np.zeros(0)
    assisted = np.array([p.angular for p in preds if p.assisted])
    rmse: dict[str, Any] = {}
    same_tick: dict[str, Any] = {}
    for target, index in (("assist_lin", 0), ("assist_ang", 1)):
        if target not in policy.targets:
            continue
        rmse[target] = _errors(ticks, lambda tk: tk.in_reaction, index)
        same_tick[target] = _errors(ticks, lambda tk: tk.at_tick, index)
    lat = np.asarray([tk.latency_ns for tk in ticks], dtype=np.float64) / 1e6
    latency = (
        {f"p{q}": float(np.percentile(lat, q)) for q in (50, 90, 99)} | {"max": float(lat.max())}
        if lat.size
        else {}
    )
    stds = [s for p in preds if p.std for s in p.std.values()]
    return {
        "artifact": {
            "name": policy.name,
            "version": policy.version,
            "content_hash": policy.manifest["content_hash"],
        },
        "ticks": len(preds),
        "assisted": sum(p.assisted for p in preds),
        "clamped": sum(p.clamped for p in preds),
        "fallbacks": dict(sorted(reasons.items())),
        "predictions": (
            {
                "angular_mean": float(angular.mean()),
                "angular_min": float(angular.min()),
                "angular_max": float(angular.max()),
                "assisted_angular_range": (
                    [float(assisted.min()), float(assisted.max())] if assisted.size else None
                ),
                "std_mean": float(np.mean(stds)) if stds else None,
            }
            if preds
            else {}
        ),
        "rmse": rmse or None,
        "rmse_same_tick": same_tick or None,
        "latency_ms": latency,
    }
