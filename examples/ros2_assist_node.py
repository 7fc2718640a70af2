"""A ROS 2 node that runs a ladpipe policy on the chair.

It subscribes to the protocol's topics (the scanners, gaze, the driver's command, ``/tf_static`` for the scanner
mounts), keeps the latest message of each, and at the protocol's rate calls ``AssistPolicy.predict`` and
publishes the command (``geometry_msgs/Twist``) and why the driver's command was passed through instead
(``std_msgs/String``, empty while the policy assists). Ages are measured on the node's clock from each message's
arrival, the rule the training data was sampled with (the recorder's receive time). Messages are handed over as
dicts (``rosidl_runtime_py``), the shape ``ladpipe replay`` reads from a log, and each role's columns are read with
the artifact's sampling plan (its field expressions), so a protocol's field mapping holds on the chair too.

The logic is :class:`AssistLoop`, plain Python that tests drive without ROS; ``rclpy`` is imported only by
:func:`main` (it comes with a ROS 2 install, not from the package index). The "latest message per topic" state is
one object, replay's (``ladpipe replay`` runs the same state over a recorded log); pass another ``state`` with the
same four members to change how samples are picked.

Run it on the chair (a sourced ROS 2 install, ``pip install 'ladpipe[runtime]'``, the gaze message package built)::

    python examples/ros2_assist_node.py --policy assist-policy --key lab.key.pub
    # publishes /assist_policy/cmd_vel and /assist_policy/fallback; --output-topic to change
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from ladpipe.runtime import AssistPolicy
from ladpipe.runtime.held import HeldInputs
from ladpipe.runtime.observation import Observation, Prediction

__all__ = ["AssistLoop", "Tick", "main"]


class LatestState(Protocol):
    """What the loop needs from the state that keeps the latest message per topic."""

    @property
    def topics(self) -> list[str]: ...

    def update(self, topic: str, t_ns: int, msg: Any) -> None: ...

    def ready(self) -> bool: ...

    def observation(self, t_ns: int) -> Observation: ...


@dataclass(frozen=True)
class Tick:
    """One tick's outcome: when, the command to publish, and the fallback reason ("" while assisting)."""

    t_ns: int
    linear: float
    angular: float
    fallback: str
    latency_ns: int

    @classmethod
    def of(cls, t_ns: int, pred: Prediction, latency_ns: int) -> Tick:
        return cls(t_ns, pred.linear, pred.angular, pred.fallback or "", latency_ns)


class AssistLoop:
    """The node without ROS: messages in (:meth:`on_message`), one command per tick out (:meth:`on_tick`)."""

    def __init__(self, policy: AssistPolicy, state: LatestState | None = None) -> None:
        self.policy = policy
        self.state: LatestState = state if state is not None else HeldInputs(policy)
        self.period_ns = round(1e9 / float(policy.manifest["protocol"]["rate_hz"]))

    @property
    def topics(self) -> list[str]:
        """Every topic the node subscribes to."""
        return list(self.state.topics)

    def on_message(self, topic: str, t_ns: int, msg: Any) -> None:
        """A message arrived on ``topic`` at ``t_ns`` (the node's clock)."""
        self.state.update(topic, t_ns, msg)

    def on_tick(self, t_ns: int) -> Tick | None:
        """The command for the tick at ``t_ns``; ``None`` (publish nothing) until every scanner and the
        driver's command have spoken."""
        if not self.state.ready():
            return None
        obs = self.state.observation(t_ns)
        t0 = time.perf_counter_ns()
        pred = self.policy.predict(obs)
        return Tick.of(t_ns, pred, time.perf_counter_ns() - t0)


def _arguments(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description="Run a ladpipe assistance policy as a ROS 2 node.")
    parser.add_argument("--policy", type=Path, required=True, help="artifact folder (dvc artifacts get ...)")
    parser.add_argument("--key", type=Path, default=None,
                        help="the lab's public key (else the trust store $LADPIPE_TRUSTED_KEYS); unsigned is refused")
    parser.add_argument("--allow-rollback", action="store_true",
                        help="run a version older than the highest this chair accepted (not recorded)")
    parser.add_argument("--output-topic", default="/assist_policy/cmd_vel", help="where the command goes")
    parser.add_argument("--fallback-topic", default="/assist_policy/fallback", help="why it passed through")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> None:
    """Start the node: subscribe to each topic once its publisher (and so its type) is seen, tick at the
    protocol's rate."""
    import rclpy
    from geometry_msgs.msg import Twist
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from rosidl_runtime_py.convert import message_to_ordereddict
    from rosidl_runtime_py.utilities import get_message
    from std_msgs.msg import String

    args = _arguments(argv)
    loop = AssistLoop(AssistPolicy.load(args.policy, public_key=args.key, allow_rollback=args.allow_rollback))
    rclpy.init()
    node = Node("ladpipe_assist")
    command = node.create_publisher(Twist, args.output_topic, 10)
    reason = node.create_publisher(String, args.fallback_topic, 10)
    subscribed: dict[str, Any] = {}

    def now_ns() -> int:
        return int(node.get_clock().now().nanoseconds)

    def subscribe_new() -> None:
        for topic, types in node.get_topic_names_and_types():
            if topic in loop.topics and topic not in subscribed and types:
                latched = QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL)
                qos = latched if topic.endswith("tf_static") else 10
                def arrived(msg: Any, t: str = topic) -> None:
                    loop.on_message(t, now_ns(), message_to_ordereddict(msg))

                subscribed[topic] = node.create_subscription(get_message(types[0]), topic, arrived, qos)
                node.get_logger().info(f"subscribed to {topic} ({types[0]})")

    def tick() -> None:
        out = loop.on_tick(now_ns())
        if out is None:
            return
        twist = Twist()
        twist.linear.x, twist.angular.z = out.linear, out.angular
        command.publish(twist)
        reason.publish(String(data=out.fallback))

    node.create_timer(0.5, subscribe_new)
    node.create_timer(loop.period_ns / 1e9, tick)
    node.get_logger().info(f"{loop.policy.name} {loop.policy.version} at {1e9 / loop.period_ns:g} Hz")
    try:
        rclpy.spin(node)
    finally:
        node.destroy_node()
        rclpy.shutdown()


if __name__ == "__main__":
    main()
