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

import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ladpipe.errors import DataError, FormatError
from ladpipe.runtime.features import MAX_SCANNER_BEAMS, ScannerGeometry
from ladpipe.runtime.fields import ColumnReader
from ladpipe.runtime.frames import TF_TOPICS, BrokenChainError, Pose2D, TfTree, frame_id
from ladpipe.runtime.observation import Command, Gaze, Observation, Prediction, Scan
from ladpipe.runtime.policy import AssistPolicy
from ladpipe.runtime.sampling import MAX_SILENCE_NS, LiveSampler, SamplingPlan

__all__ = ["replay_log"]

class _State:
    """What the chair holds at a tick: the latest message per topic (``ladpipe.runtime.sampling``'s live
    sampler, run on the artifact's sampling plan), each role's columns read with the plan's field expressions,
    and its scanners' geometry."""

    def __init__(self, policy: AssistPolicy) -> None:
        manifest = policy.manifest
        self.plan = SamplingPlan.from_dict(manifest["sampling"])
        self.sampler = LiveSampler(self.plan)
        self.readers = {s.role: ColumnReader(s.columns) for s in self.plan.streams if s.role != "scans"}
        scans = self.plan.stream("scans")
        self.scan_topics: list[str] = list(
            scans.topics if scans is not None else [s["topic"] for s in manifest["features"]["scanners"]]
        )
        self.role_topic = {s.role: s.topics[0] for s in self.plan.streams if s.role != "scans"}
        topics = manifest["protocol"].get("topics", {})
        self.tf_topics = list(dict.fromkeys((topics.get("tf_static", TF_TOPICS[0]), *TF_TOPICS)))
        self.base = str(manifest["protocol"].get("base_frame", "base_link"))
        self.tf = TfTree()
        self.geometry: dict[str, ScannerGeometry] = {}
        self.fallback_geometry = dict(zip(self.scan_topics, policy.scanners, strict=False))
        self.mounts: dict[str, dict[str, Any]] = {}  # per scanner: where its mount came from, for the summary

    @property
    def topics(self) -> list[str]:
        wanted = ("gaze", "user_cmd", "assist_cmd", "help")
        return list(dict.fromkeys([*self.scan_topics, *(self.role_topic[r] for r in wanted if r in self.role_topic),
                                   *self.tf_topics]))

    def update(self, topic: str, t_ns: int, msg: Any) -> None:
        if topic in self.tf_topics:
            try:
                moved = self.tf.add(msg["transforms"] or [])
            except (KeyError, TypeError) as err:
                raise FormatError(
                    f"malformed transform on {topic}: missing {err}",
                    fix="each transform needs header.frame_id, child_frame_id, transform",
                ) from err
            if moved:
                self.geometry.clear()
            if topic not in self.sampler.topics:
                return
        self.sampler.update(topic, t_ns, msg)

    def ready(self) -> bool:
        user = self.role_topic.get("user_cmd")
        return all(self.sampler.has(t) for t in self.scan_topics) and user is not None and self.sampler.has(user)

    def _read(self, role: str, held: tuple[int, Any] | None) -> dict[str, float] | None:
        if held is None or role not in self.readers:
            return None
        return self.readers[role].read(held[1])

    def _geometry(self, topic: str, msg: Any) -> ScannerGeometry | None:
        """The scanner's layout (from its scan) and mount: from TF, else the manifest's, noted in ``mounts``."""
        if topic not in self.geometry:
            frame = frame_id(str(msg["header"]["frame_id"]))
            try:
                mount = self.tf.pose(frame, self.base)
                source = "tf"
            except BrokenChainError:
                fallback = self.fallback_geometry.get(topic)
                if fallback is None:
                    self.mounts[topic] = {"frame": frame, "source": None}
                    return None
                mount = Pose2D(fallback.mount_x, fallback.mount_y, fallback.mount_yaw)
                source = "manifest"
            self.mounts[topic] = {"frame": frame, "source": source}
            self.geometry[topic] = ScannerGeometry(
                angle_min=float(msg["angle_min"]),
                angle_increment=float(msg["angle_increment"]),
                n_beams=len(msg["ranges"]),
                range_min=float(msg["range_min"]),
                range_max=float(msg["range_max"]),
                mount_x=mount.x,
                mount_y=mount.y,
                mount_yaw=mount.yaw,
            )
        return self.geometry[topic]

    def observation(self, t_ns: int) -> Observation:
        """Every input's latest message with its receive time; the policy decides what is too old."""
        scans: list[Scan | None] = []
        for topic in self.scan_topics:
            item = self.sampler.latest(topic)
            if item is None:
                scans.append(None)
                continue
            stamp, msg = item
            scans.append(Scan(np.asarray(msg["ranges"], dtype=np.float64), stamp, self._geometry(topic, msg)))
        gaze = None
        g_held = self.sampler.latest(self.role_topic.get("gaze", ""))
        if (g := self._read("gaze", g_held)) is not None and "gaze_yaw" in g and g_held is not None:
            gaze = Gaze(g["gaze_yaw"], bool(g.get("gaze_valid", 1.0)), g.get("gaze_confidence", 1.0), g_held[0])
        user = None
        u_held = self.sampler.latest(self.role_topic.get("user_cmd", ""))
        if (u := self._read("user_cmd", u_held)) is not None and u_held is not None:
            user = Command(u.get("user_lin", float("nan")), u.get("user_ang", float("nan")), u_held[0])
        return Observation(scans=scans, gaze=gaze, user=user, t_ns=t_ns)

    def demonstrator(self, t_ns: int) -> tuple[float, float] | None:
        """The demonstrator's command usable at ``t_ns`` under the plan's maximum age, for the RMSE."""
        a = self._read("assist_cmd", self.sampler.get(self.role_topic.get("assist_cmd", ""), t_ns))
        if a is None or "assist_ang" not in a:
            return None
        return a.get("assist_lin", float("nan")), a["assist_ang"]

    def help(self, t_ns: int) -> bool:
        h = self._read("help", self.sampler.get(self.role_topic.get("help", ""), t_ns))
        return bool(h and h.get("help"))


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
    msg_dirs: Sequence[str | Path] | None = None,
) -> dict[str, Any]:
    """Replay ``log`` through the policy in ``artifact_dir`` (loaded as :meth:`AssistPolicy.load` does:
    signed by ``public_key`` or a key of the trust store, unless ``allow_unsigned``); returns a JSON-friendly
    summary. The log is read through :class:`ladpipe.ingest.messages.LogMessages`, so it is every log
    ``ladpipe ingest`` reads, decoded the same way (``msg_dirs``: custom ``.msg`` folders, as for ingest)::

        from ladpipe.runtime.replay import replay_log
        summary = replay_log("models/assist-policy", "data/raw/test-C-track2-help.mcap", public_key="lab.key.pub")
        print(summary["ticks"], summary["rmse"], summary["latency_ms"])
    """
    policy = AssistPolicy.load(
        Path(artifact_dir),
        public_key=None if public_key is None else Path(public_key),
        trust=None if trust is None else Path(trust),
        allow_unsigned=allow_unsigned,
    )
    state = _State(policy)
    period = round(1e9 / float(policy.manifest["protocol"]["rate_hz"]))
    next_tick: int | None = None
    preds: list[Prediction] = []
    latency_ns: list[int] = []
    demo: list[tuple[float, float] | None] = []
    helps: list[bool] = []

    def tick(t_ns: int) -> None:
        obs = state.observation(t_ns)
        t0 = time.perf_counter_ns()
        pred = policy.predict(obs)
        latency_ns.append(time.perf_counter_ns() - t0)
        preds.append(pred)
        demo.append(state.demonstrator(t_ns))
        helps.append(state.help(t_ns))

    from ladpipe.ingest.messages import LogMessages  # the readers ingest uses (pyarrow): loaded only here

    log = Path(log)
    if not log.exists():
        raise FormatError("log not found", path=log, fix="pass a .mcap, .bag, .db3 or ROS 2 bag folder")
    silences = 0
    with LogMessages(log, state.topics, msg_dirs=msg_dirs) as messages:
        _check_scanners(messages, state.scan_topics, log)
        for topic, t_ns, msg in messages:
            if next_tick is not None and t_ns - next_tick > MAX_SILENCE_NS:  # a far-off log time: no ticks between
                silences += 1
                next_tick = (t_ns // period + 1) * period
            while next_tick is not None and next_tick < t_ns:  # a message at the tick's time is in it
                tick(next_tick)
                next_tick += period
            state.update(topic, t_ns, msg)
            if next_tick is None and state.ready():
                next_tick = (t_ns // period + 1) * period
    if not preds:
        raise DataError(
            f"no tick to replay: the log never carries all of the protocol's inputs ({', '.join(state.topics)})",
            path=log,
            fix="replay a log recorded with this protocol's topics",
        )
    summary = _summary(policy, preds, latency_ns, demo, helps)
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
    return summary


def _summary(
    policy: AssistPolicy,
    preds: list[Prediction],
    latency_ns: list[int],
    demo: list[tuple[float, float] | None],
    helps: list[bool],
) -> dict[str, Any]:
    reasons = Counter(p.fallback for p in preds if p.fallback is not None)
    angular = np.array([p.angular for p in preds]) if preds else np.zeros(0)
    assisted = np.array([p.angular for p in preds if p.assisted])
    rmse: dict[str, Any] = {}
    for target, index in (("assist_lin", 0), ("assist_ang", 1)):
        if target not in policy.targets:
            continue
        sent = [p.as_array()[index] for p, d in zip(preds, demo, strict=True) if d is not None]
        ref = [d[index] for d in demo if d is not None]
        on = [
            (p.as_array()[index], d[index])
            for p, d in zip(preds, demo, strict=True)
            if d is not None and p.assisted
        ]
        hp = [
            (p.as_array()[index], d[index])
            for p, d, h in zip(preds, demo, helps, strict=True)
            if d is not None and h
        ]
        rmse[target] = {
            "all": _rmse(sent, ref),
            "n": len(ref),
            "assisted": _rmse([a for a, _ in on], [b for _, b in on]),
            "n_assisted": len(on),
            "help": _rmse([a for a, _ in hp], [b for _, b in hp]),
            "n_help": len(hp),
        }
    lat = np.asarray(latency_ns, dtype=np.float64) / 1e6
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
        "latency_ms": latency,
    }
