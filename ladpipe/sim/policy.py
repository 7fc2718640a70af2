"""A learned policy as the simulated chair's assistant: :class:`PolicyAssistant` wraps
:class:`ladpipe.runtime.AssistPolicy` exactly as the wheelchair runs it.

At each grid tick the runtime gets only what the chair's sensors hold (a ``ChairView``):
the three raw scans in the artifact's scanner order, each with its layout and mount (the LaserScan fields and
``/tf_static``, i.e. the simulator's scanner config), the latest gaze estimate as published (valid flag and
confidence included) and the driver's joystick command, all with their receive times, so the runtime's own
staleness checks apply. Its :class:`~ladpipe.runtime.Prediction` becomes the command: on a fallback the
driver's live command; otherwise the predicted targets on their axes (``assist_ang`` -> angular,
``assist_lin`` -> linear) and the driver's live command on bypassed axes.

Scalar features other than the gaze and the user's command (the 2016 protocol's) come from the same sensors:
``joint_lin``/``joint_ang`` the latest ``/cmd_vel``, ``min_range`` the nearest return of the merged scans
(``merge_scans`` at the artifact's beam count, as the sync stage computes it). Under the 2016 shared control
(:mod:`ladpipe.sim.shared`) the command is the target of the assistant's hand on her device; a fallback
releases the device.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

from ladpipe.errors import UsageError
from ladpipe.runtime import AssistPolicy, Command, Gaze, Scan, ScannerGeometry
from ladpipe.runtime import Observation as RuntimeObservation
from ladpipe.runtime.features import merge_scans
from ladpipe.sim.assistant import ChairView, OnboardCommand
from ladpipe.sim.config import PolicyConfig

__all__ = ["PolicyAssistant", "artifact_info", "reason_kind"]

#: The command axis each target drives.
_AXIS = {"assist_lin": "lin", "assist_ang": "ang"}


def reason_kind(reason: str) -> str:
    """A fallback reason without its numbers (``gaze confidence 0.41 below 0.50`` -> ``gaze confidence # below
    #``), so reasons can be counted by kind."""
    return re.sub(r"-?\d+(\.\d+)?", "#", reason)


def artifact_info(policy: AssistPolicy) -> dict[str, Any]:
    """Name, version and content hash of a loaded artifact (for log metadata and sessions.yaml)."""
    return {
        "name": policy.name,
        "version": policy.version,
        "content_hash": str(policy.manifest.get("content_hash", "")),
    }


class PolicyAssistant:
    """An :class:`~ladpipe.sim.assistant.OnboardAssistant` backed by a verified policy artifact."""

    def __init__(
        self,
        policy: AssistPolicy,
        scan_topics: list[str],
        geometry: list[ScannerGeometry],
        cfg: PolicyConfig | None = None,
    ) -> None:
        cfg = cfg or PolicyConfig()
        self.policy = policy
        self.geometry = geometry
        self.latency_s = cfg.latency_s
        self.rate_hz = float(cfg.rate_hz or policy.manifest["protocol"]["rate_hz"])
        wanted = [str(s["topic"]) for s in policy.manifest["features"].get("scanners", [])]
        missing = [t for t in wanted if t not in scan_topics]
        if missing:
            raise UsageError(
                f"the policy reads scanners {missing} that the simulated chair does not have",
                path=policy.path,
                fix=f"use an artifact trained on {scan_topics}",
            )
        self.order = [scan_topics.index(t) for t in wanted]
        self.drives = {_AXIS[t] for t in policy.targets if t in _AXIS}

    @classmethod
    def load(
        cls,
        path: Path,
        scan_topics: list[str],
        geometry: list[ScannerGeometry],
        cfg: PolicyConfig | None = None,
    ) -> PolicyAssistant:
        """Verify and load the artifact at ``path`` (a refused artifact raises ``VerificationError``)."""
        # the simulator's closed loop runs the lab's own fresh artifact: unsigned explicitly allowed
        return cls(AssistPolicy.load(path, allow_unsigned=True), scan_topics, geometry, cfg)

    def observation(self, view: ChairView) -> RuntimeObservation:
        """The runtime's raw observation for a chair view."""
        scans: list[Scan | None] = []
        for i in self.order:
            item = view.scans[i]
            scans.append(None if item is None else Scan(item[1], item[0], self.geometry[i]))
        gaze = None if view.gaze is None else Gaze(view.gaze[1], view.gaze[2], view.gaze[3], view.gaze[0])
        user = None if view.user is None else Command(view.user[1], view.user[2], view.user[0])
        return RuntimeObservation(scans=scans, gaze=gaze, user=user, t_ns=view.t_ns, extra=self.extra(view))

    def extra(self, view: ChairView) -> dict[str, float]:
        """The scalar features beyond gaze and user command that the artifact reads (absent ones left out, so
        the runtime falls back with ``feature ... missing``)."""
        wanted = set(self.policy.spec.scalars)
        out: dict[str, float] = {}
        if view.joint is not None:
            out.update(joint_lin=view.joint[1], joint_ang=view.joint[2])
        latest = [view.scans[i] for i in self.order]
        ranges = [item[1] for item in latest if item is not None]
        if "min_range" in wanted and ranges and len(ranges) == len(latest):
            merged = merge_scans(ranges, [self.geometry[i] for i in self.order], beams=self.policy.spec.beams)
            nearest = float(merged.min())
            if math.isfinite(nearest):
                out["min_range"] = nearest
        return {k: v for k, v in out.items() if k in wanted}

    def tick(self, view: ChairView) -> OnboardCommand:
        pred = self.policy.predict(self.observation(view))
        published = (float(pred.linear), float(pred.angular))
        if pred.fallback is not None:
            reason = reason_kind(pred.fallback)
            if view.user is None:  # the runtime's answer without a driver command: stop
                return OnboardCommand(0.0, 0.0, published, reason, pred.clamped)
            return OnboardCommand(None, None, published, reason, pred.clamped)
        return OnboardCommand(
            published[0] if "lin" in self.drives else None,
            published[1] if "ang" in self.drives else None,
            published,
            None,
            pred.clamped,
        )
