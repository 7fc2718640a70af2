"""Frames and transforms, once (ladpipe.runtime.frames): frame ids, yaw, TF chains, as sync and replay use them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ladpipe.runtime.frames import BrokenChainError, Pose2D, TfTree, frame_id, quaternion_yaw


def _tf(parent: str, child: str, x: float, y: float, yaw: float) -> dict[str, object]:
    return {
        "header": {"frame_id": parent},
        "child_frame_id": child,
        "transform": {
            "translation": {"x": x, "y": y, "z": 0.3},
            "rotation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)},
        },
    }


def test_frame_ids_lose_their_leading_slash() -> None:
    assert frame_id("/base_link") == frame_id("base_link") == "base_link"
    assert frame_id("/ns/laser") == "ns/laser"


def test_quaternion_yaw_on_floats_and_arrays() -> None:
    yaws = np.array([-3.0, -1.0, 0.0, 0.5, 3.1])
    q = [np.zeros(5), np.zeros(5), np.sin(yaws / 2), np.cos(yaws / 2)]
    assert np.allclose(quaternion_yaw(*q), yaws)
    one = quaternion_yaw(0.0, 0.0, math.sin(0.25), math.cos(0.25))
    assert isinstance(one, float) and one == pytest.approx(0.5)
    # roll and pitch do not leak into yaw: a quarter turn about x then a yaw of 0.3
    roll = (math.sin(math.pi / 4), 0.0, 0.0, math.cos(math.pi / 4))
    yaw = (0.0, 0.0, math.sin(0.15), math.cos(0.15))
    w1, x1, y1, z1 = yaw[3], yaw[0], yaw[1], yaw[2]
    w2, x2, y2, z2 = roll[3], roll[0], roll[1], roll[2]
    qx = w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2
    qy = w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2
    qz = w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2
    qw = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
    assert quaternion_yaw(qx, qy, qz, qw) == pytest.approx(0.3)


def test_chains_compose_across_slashed_and_plain_frame_ids() -> None:
    tree = TfTree()
    assert tree.add([_tf("/base_link", "mast", 0.5, 0.0, math.pi / 2), _tf("mast", "/laser", 0.2, 0.0, 0.1)])
    pose = tree.pose("/laser", "base_link")
    assert (pose.x, pose.y, pose.yaw) == pytest.approx((0.5, 0.2, math.pi / 2 + 0.1))
    assert tree.pose("base_link", "/base_link") == Pose2D(0.0, 0.0, 0.0)


def test_add_says_whether_an_edge_moved() -> None:
    tree = TfTree()
    assert tree.add([_tf("base_link", "laser", 0.1, 0.0, 0.0)])
    assert not tree.add([_tf("/base_link", "/laser", 0.1, 0.0, 0.0)])
    assert tree.add([_tf("base_link", "laser", 0.2, 0.0, 0.0)])
    assert tree.pose("laser", "base_link").x == pytest.approx(0.2)


def test_a_broken_chain_or_a_cycle_names_the_frames() -> None:
    tree = TfTree()
    tree.add([_tf("odom", "base_link", 1.0, 0.0, 0.0), _tf("a", "b", 0, 0, 0), _tf("b", "a", 0, 0, 0)])
    with pytest.raises(BrokenChainError) as err:
        tree.pose("laser", "base_link")
    assert err.value.frame == "laser" and err.value.known == ["a", "b", "base_link"]
    with pytest.raises(BrokenChainError):
        tree.pose("a", "base_link")
    with pytest.raises(KeyError):
        tree.add([{"header": {"frame_id": "x"}, "child_frame_id": "y"}])
