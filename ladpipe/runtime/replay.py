"""``ladpipe replay``: run a recorded session through a policy tick by tick at the grid rate, as the chair
would.

At each tick the policy sees the latest message received on each stream (nothing from the future), with ages
measured on the log clock. Ticks start once every scanner and the joystick have spoken. Scanner layouts come
from the scans themselves and their mounts from ``/tf_static`` (the manifest's geometry where the log lacks them).
The log is read through :class:`ladpipe.ingest.messages.LogMessages`: every message is the row ``ladpipe ingest``
writes for it, so replay reads every log ingest reads, and decodes it the same way.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ladpipe.errors import FormatError
from ladpipe.runtime.features import ScannerGeometry
from ladpipe.runtime.frames import TF_TOPICS, BrokenChainError, Pose2D, TfTree, frame_id
from ladpipe.runtime.observation import Command, Gaze, Observation, Prediction, Scan
from ladpipe.runtime.policy import AssistPolicy

__all__ = ["replay_log"]

_DEMO_MAX_AGE_NS = 100_000_000


class _State:
    """The latest message per stream, and what the chair knows about its scanners."""

    def __init__(self, policy: AssistPolicy) -> None:
        topics = policy.manifest["protocol"].get("topics", {})
        self.scan_topics: list[str] = list(
            topics.get("scans", [s["topic"] for s in policy.manifest["features"]["scanners"]])
        )
        self.roles = {
            topics.get(r, d): r
            for r, d in (
                ("gaze", "/gaze"),
                ("user_cmd", "/user/cmd_vel"),
                ("assist_cmd", "/assist/cmd_vel"),
                ("help", "/help_button"),
            )
        }
        self.tf_topics = list(dict.fromkeys((topics.get("tf_static", TF_TOPICS[0]), *TF_TOPICS)))
        self.base = str(policy.manifest["protocol"].get("base_frame", "base_link"))
        self.tf = TfTree()
        self.latest: dict[str, tuple[int, Any]] = {}
        self.geometry: dict[str, ScannerGeometry] = {}
        self.fallback_geometry = dict(zip(self.scan_topics, policy.scanners, strict=False))
        self.mounts: dict[str, dict[str, Any]] = {}  # per scanner: where its mount came from, for the summary

    @property
    def topics(self) -> list[str]:
        return [*self.scan_topics, *self.roles, *self.tf_topics]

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
            return
        self.latest[topic] = (t_ns, msg)

    def ready(self) -> bool:
        return all(t in self.latest for t in self.scan_topics) and self._topic("user_cmd") in self.latest

    def _topic(self, role: str) -> str:
        return next((t for t, r in self.roles.items() if r == role), "")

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
        scans: list[Scan | None] = []
        for topic in self.scan_topics:
            item = self.latest.get(topic)
            if item is None:
                scans.append(None)
                continue
            stamp, msg = item
            scans.append(Scan(np.asarray(msg["ranges"], dtype=np.float64), stamp, self._geometry(topic, msg)))
        gaze = None
        if (g := self.latest.get(self._topic("gaze"))) is not None:
            gaze = Gaze(float(g[1]["yaw"]), bool(g[1]["valid"]), float(g[1]["confidence"]), g[0])
        user = None
        if (u := self.latest.get(self._topic("user_cmd"))) is not None:
            twist = _twist(u[1])
            user = Command(float(twist["linear"]["x"]), float(twist["angular"]["z"]), u[0])
        return Observation(scans=scans, gaze=gaze, user=user, t_ns=t_ns)

    def demonstrator(self, t_ns: int) -> tuple[float, float] | None:
        item = self.latest.get(self._topic("assist_cmd"))
        if item is None or t_ns - item[0] > _DEMO_MAX_AGE_NS:
            return None
        twist = _twist(item[1])
        return float(twist["linear"]["x"]), float(twist["angular"]["z"])

    def help(self) -> bool:
        item = self.latest.get(self._topic("help"))
        return bool(item[1]["data"]) if item is not None else False


def _twist(row: dict[str, Any]) -> dict[str, Any]:
    """The Twist of a Twist or TwistStamped row."""
    inner = row.get("twist")
    return inner if isinstance(inner, dict) else row


def _rmse(a: list[float], b: list[float]) -> float | None:
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2))) if a else None


def replay_log(
    artifact_dir: str | Path,
    log: str | Path,
    *,
    public_key: str | Path | None = None,
    msg_dirs: Sequence[str | Path] | None = None,
) -> dict[str, Any]:
    """Replay ``log`` through the policy in ``artifact_dir``; returns a JSON-friendly summary.

    The log is read through :class:`ladpipe.ingest.messages.LogMessages`, so it is every log ``ladpipe
    ingest`` reads, decoded the same way (``msg_dirs``: custom ``.msg`` folders, as for ingest)::

        from ladpipe.runtime.replay import replay_log
        summary = replay_log("models/assist-policy", "data/raw/test-C-track2-help.mcap")
        print(summary["ticks"], summary["rmse"], summary["latency_ms"])
    """
    policy = AssistPolicy.load(Path(artifact_dir), public_key=None if public_key is None else Path(public_key))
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
        helps.append(state.help())

    from ladpipe.ingest.messages import LogMessages  # the readers ingest uses (pyarrow): loaded only here

    log = Path(log)
    if not log.exists():
        raise FormatError("log not found", path=log, fix="pass a .mcap, .bag, .db3 or ROS 2 bag folder")
    with LogMessages(log, state.topics, msg_dirs=msg_dirs) as messages:
        for topic, t_ns, msg in messages:
            while next_tick is not None and next_tick <= t_ns:
                tick(next_tick)
                next_tick += period
            state.update(topic, t_ns, msg)
            if next_tick is None and state.ready():
                next_tick = (t_ns // period + 1) * period
    summary = _summary(policy, preds, latency_ns, demo, helps)
    summary["log"] = {"path": str(log), "complete": messages.complete, "warnings": list(messages.warnings)}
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
