"""bag_replay's QoS choice from the recorded offers (no DDS: QoS profiles are plain objects)."""
from __future__ import annotations

import pytest
from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

from robot_control.bag import QosProfile, TopicInfo
from robot_control.nodes.bag_replay import DEFAULT_DEPTH, LATCHED_DEPTH, replay_qos
from robot_control.ros.names import PUBLISHER_DEPTH


def topic(*offers: QosProfile) -> TopicInfo:
    return TopicInfo('/t', 'std_msgs/msg/String', 'cdr', tuple(offers), 1)


def test_no_recorded_qos_is_reliable_volatile_and_as_deep_as_our_publishers() -> None:
    qos = replay_qos(topic())
    assert (qos.history, qos.depth) == (HistoryPolicy.KEEP_LAST, PUBLISHER_DEPTH)
    assert qos.reliability == ReliabilityPolicy.RELIABLE
    assert qos.durability == DurabilityPolicy.VOLATILE
    assert DEFAULT_DEPTH == PUBLISHER_DEPTH > 10


@pytest.mark.parametrize('history', ['unknown', 'keep_last'])
def test_unknown_depth_from_the_graph_becomes_the_default_depth(history: str) -> None:
    qos = replay_qos(topic(QosProfile(history=history, depth=0)))
    assert (qos.history, qos.depth) == (HistoryPolicy.KEEP_LAST, DEFAULT_DEPTH)


def test_a_recorded_depth_is_kept_and_the_deepest_offer_wins() -> None:
    qos = replay_qos(topic(QosProfile(depth=5), QosProfile(depth=42)))
    assert (qos.history, qos.depth) == (HistoryPolicy.KEEP_LAST, 42)


def test_latched_only_when_every_offer_is_and_then_deep() -> None:
    latched = QosProfile(depth=0, durability='transient_local')
    qos = replay_qos(topic(latched))
    assert (qos.durability, qos.depth) == (DurabilityPolicy.TRANSIENT_LOCAL, LATCHED_DEPTH)
    mixed = replay_qos(topic(latched, QosProfile(depth=0)))
    assert (mixed.durability, mixed.depth) == (DurabilityPolicy.VOLATILE, DEFAULT_DEPTH)


def test_best_effort_when_any_offer_is() -> None:
    qos = replay_qos(topic(QosProfile(), QosProfile(reliability='best_effort')))
    assert qos.reliability == ReliabilityPolicy.BEST_EFFORT


def test_keep_all_when_every_offer_is() -> None:
    qos = replay_qos(topic(QosProfile(history='keep_all', depth=0)))
    assert qos.history == HistoryPolicy.KEEP_ALL
