"""The ROS 2 node's logic without ROS: a recorded session's messages in, at the protocol rate, give the same
ticks, commands and fallback reasons as ``ladpipe replay``; stale inputs fall back; nothing before it is ready."""

from __future__ import annotations

import importlib.util
import sys
from collections import Counter
from pathlib import Path
from types import ModuleType

import pytest

from ladpipe.replay import replay_log
from ladpipe.runtime import AssistPolicy
from tests.helpers.paths import REPO

NODE = REPO / "examples" / "ros2_assist_node.py"


@pytest.fixture(scope="module")
def node() -> ModuleType:
    spec = importlib.util.spec_from_file_location("ros2_assist_node", NODE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["ros2_assist_node"] = module
    spec.loader.exec_module(module)
    assert "rclpy" not in sys.modules  # imported lazily: the logic runs without ROS
    return module


def test_loop_matches_replay(node: ModuleType, built_policy: Path, sim_log: Path) -> None:
    loop = node.AssistLoop(AssistPolicy.load(built_policy, allow_unsigned=True))
    assert loop.period_ns == 250_000_000  # the protocol's 4 Hz
    ticks = []
    next_tick: int | None = None
    from ladpipe.ingest.messages import LogMessages

    with LogMessages(sim_log, loop.topics) as log:
        messages = list(log)
    for topic, t_ns, msg in messages:
        while next_tick is not None and next_tick < t_ns:
            ticks.append(loop.on_tick(next_tick))
            next_tick += loop.period_ns
        loop.on_message(topic, t_ns, msg)
        if next_tick is None and not loop.state.ready():
            assert loop.on_tick(t_ns) is None  # silent until every scanner and the driver have spoken
        elif next_tick is None:
            next_tick = (t_ns // loop.period_ns + 1) * loop.period_ns
    assert all(t is not None for t in ticks)
    replayed = replay_log(built_policy, sim_log, allow_unsigned=True)
    assert len(ticks) == replayed["ticks"]
    assert sum(t.fallback == "" for t in ticks) == replayed["assisted"] > 0
    assert dict(Counter(t.fallback for t in ticks if t.fallback)) == replayed["fallbacks"]
    assisted = [t.angular for t in ticks if not t.fallback]
    assert [round(min(assisted), 12), round(max(assisted), 12)] == [
        round(v, 12) for v in replayed["predictions"]["assisted_angular_range"]]

    late = loop.on_tick(ticks[-1].t_ns + 5_000_000_000)  # 5 s without a message: every input is stale
    assert late is not None and "stale" in late.fallback


def test_not_ready_publishes_nothing(node: ModuleType, built_policy: Path) -> None:
    loop = node.AssistLoop(AssistPolicy.load(built_policy, allow_unsigned=True))
    assert loop.on_tick(1_000_000_000) is None
    assert set(loop.topics) >= {"/user/cmd_vel", "/tf_static"}
