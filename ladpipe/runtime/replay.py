"""``ladpipe replay``: run a recorded session through a policy tick by tick at the grid rate, as the chair
would.

At each tick the policy sees the latest message received on each stream (nothing from the future), with ages
measured on the log clock. Ticks start once every scanner and the joystick have spoken. Scanner layouts come
from
the scans themselves and their mounts from ``/tf_static`` (the manifest's geometry where the log lacks them).
"""

from __future__ import annotations

import math
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from ladpipe.errors import DataError
from ladpipe.runtime.features import ScannerGeometry
from ladpipe.runtime.logs import iter_messages
from ladpipe.runtime.observation import Command, Gaze, Observation, Prediction, Scan
from ladpipe.runtime.policy import AssistPolicy

__all__ = ["replay_log"]

_DEMO_MAX_AGE_NS = 100_000_000


def _stamp_yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _mount(
    tf: dict[str, tuple[str, float, float, float]], frame: str, base: str
) -> tuple[float, float, float]:
    """Compose 2-D poses from ``frame`` up to ``base``; raise KeyError when the chain is broken."""
    x, y, yaw = 0.0, 0.0, 0.0
    seen = 0
    while frame != base:
        parent, px, py, pyaw = tf[frame]
        x, y = px + math.cos(pyaw) * x - math.sin(pyaw) * y, py + math.sin(pyaw) * x + math.cos(pyaw) * y
        yaw += pyaw
        frame = parent
        seen += 1
        if seen > 32:
            raise KeyError(frame)
    return x, y, yaw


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
                ("tf_static", "/tf_static"),
            )
        }
        self.base = "base_link"
        self.tf: dict[str, tuple[str, float, float, float]] = {}
        self.latest: dict[str, tuple[int, Any]] = {}
        self.geometry: dict[str, ScannerGeometry] = {}
        self.fallback_geometry = dict(zip(self.scan_topics, policy.scanners, strict=False))

    @property
    def topics(self) -> list[str]:
        return [*self.scan_topics, *self.roles]

    def update(self, topic: str, t_ns: int, msg: Any) -> None:
        if self.roles.get(topic) == "tf_static":
            for tr in msg.transforms:
                q, p = tr.transform.rotation, tr.transform.translation
                self.tf[tr.child_frame_id] = (tr.header.frame_id, p.x, p.y, _stamp_yaw(q))
            self.geometry.clear()
            return
        self.latest[topic] = (t_ns, msg)

    def ready(self) -> bool:
        return all(t in self.latest for t in self.scan_topics) and self._topic("user_cmd") in self.latest

    def _topic(self, role: str) -> str:
        return next((t for t, r in self.roles.items() if r == role), "")

    def _geometry(self, topic: str, msg: Any) -> ScannerGeometry | None:
        if topic not in self.geometry:
            try:
                mx, my, myaw = _mount(self.tf, str(msg.header.frame_id), self.base)
            except KeyError:
                fallback = self.fallback_geometry.get(topic)
                if fallback is None:
                    return None
                mx, my, myaw = fallback.mount_x, fallback.mount_y, fallback.mount_yaw
            self.geometry[topic] = ScannerGeometry(
                angle_min=float(msg.angle_min),
                angle_increment=float(msg.angle_increment),
                n_beams=len(msg.ranges),
                range_min=float(msg.range_min),
                range_max=float(msg.range_max),
                mount_x=mx,
                mount_y=my,
                mount_yaw=myaw,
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
            scans.append(Scan(np.asarray(msg.ranges, dtype=np.float64), stamp, self._geometry(topic, msg)))
        gaze = None
        if (g := self.latest.get(self._topic("gaze"))) is not None:
            gaze = Gaze(float(g[1].yaw), bool(g[1].valid), float(g[1].confidence), g[0])
        user = None
        if (u := self.latest.get(self._topic("user_cmd"))) is not None:
            user = Command(float(u[1].linear.x), float(u[1].angular.z), u[0])
        return Observation(scans=scans, gaze=gaze, user=user, t_ns=t_ns)

    def demonstrator(self, t_ns: int) -> tuple[float, float] | None:
        item = self.latest.get(self._topic("assist_cmd"))
        if item is None or t_ns - item[0] > _DEMO_MAX_AGE_NS:
            return None
        twist = getattr(item[1], "twist", item[1])
        return float(twist.linear.x), float(twist.angular.z)

    def help(self) -> bool:
        item = self.latest.get(self._topic("help"))
        return bool(item[1].data) if item is not None else False


def _rmse(a: list[float], b: list[float]) -> float | None:
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2))) if a else None


def replay_log(
    artifact_dir: Path,
    log: Path,
    *,
    public_key: Path | None = None,
    trust: Path | None = None,
    allow_unsigned: bool = False,
) -> dict[str, Any]:
    """Replay ``log`` through the policy in ``artifact_dir`` (loaded as :meth:`AssistPolicy.load` does);
    returns a JSON-friendly summary."""
    policy = AssistPolicy.load(artifact_dir, public_key=public_key, trust=trust, allow_unsigned=allow_unsigned)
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

    for topic, t_ns, msg in iter_messages(Path(log), state.topics):
        while next_tick is not None and next_tick <= t_ns:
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
    return _summary(policy, preds, latency_ns, demo, helps)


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
