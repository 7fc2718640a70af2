"""What the chair holds at a tick: the latest message of every input topic, read by the artifact's plan.

One class, fed message by message, turns the latest scans, gaze and joystick (and the transforms that mount the
scanners) into the :class:`~ladpipe.runtime.observation.Observation` the policy predicts from. ``ladpipe replay``
feeds it a recorded log and the chair's ROS node live topics, so both hold exactly the same inputs.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ladpipe.errors import FormatError
from ladpipe.runtime.features import ScannerGeometry
from ladpipe.runtime.fields import ColumnReader
from ladpipe.runtime.frames import TF_TOPICS, BrokenChainError, Pose2D, TfTree, frame_id
from ladpipe.runtime.observation import Command, Gaze, Observation, Scan
from ladpipe.runtime.policy import AssistPolicy
from ladpipe.runtime.sampling import LiveSampler, SamplingPlan

__all__ = ["HeldInputs"]


class HeldInputs:
    """What the chair holds at a tick: the latest message per topic (``ladpipe.runtime.sampling``'s live
    sampler, run on the artifact's sampling plan), each role's columns read with the plan's field expressions,
    and its scanners' geometry. Fed message by message (:meth:`update`) by a replayed log or a live node;
    :meth:`observation` is what :meth:`AssistPolicy.predict` gets at a tick."""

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

    def ages(self, obs: Observation) -> dict[str, int | None]:
        """Each input's age at the tick (the oldest scanner's for the scans), ``None`` where it is missing."""
        t = obs.t_ns or 0
        scans = [s.stamp_ns for s in obs.scans if s is not None and s.stamp_ns is not None]
        return {
            "scans": t - min(scans) if len(scans) == len(obs.scans) and scans else None,
            "gaze": None if obs.gaze is None or obs.gaze.stamp_ns is None else t - obs.gaze.stamp_ns,
            "user_cmd": None if obs.user is None or obs.user.stamp_ns is None else t - obs.user.stamp_ns,
        }

    def help(self, t_ns: int) -> bool:
        h = self._read("help", self.sampler.get(self.role_topic.get("help", ""), t_ns))
        return bool(h and h.get("help"))
