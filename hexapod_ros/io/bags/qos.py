"""The offered QoS profiles a bag stores per topic (metadata.yaml ``offered_qos_profiles``, and the MCAP channel's
``offered_qos_profiles`` metadata), as rosbags ``Qos``: :func:`contract_qos`, :data:`INFINITE`.

rosbag2 (Jazzy, metadata version 9) writes ``offered_qos_profiles`` as a YAML list of profiles, one per publisher
the recorder saw, each with ``history``, ``depth``, ``reliability``, ``durability``, ``deadline``, ``lifespan``,
``liveliness``, ``liveliness_lease_duration`` (``{sec, nsec}``) and ``avoid_ros_namespace_conventions``; the enums as
lower-case names (``keep_last``, ``reliable``, ``transient_local``, ``automatic``); an infinite duration as
``RMW_DURATION_INFINITE`` = ``{sec: 9223372036, nsec: 854775807}`` (rosbag2_storage/src/rosbag2_storage/qos.cpp and
include/rosbag2_storage/yaml.hpp). ``ros2 bag play`` offers each topic again with the recorded profile (when all
publishers offered the same), so a topic recorded transient local is latched for late joiners on replay.

A bag written without a graph (:class:`~hexapod_ros.io.bags.BagWriter`: ``hexapod-sysid simulate``, the sysid node's
live buffer) stores what the project's own publishers offer: :data:`hexapod_ros.contract.QOS` (reliable, keep last,
transient local for the latched topics), with the durations and liveliness an rclpy publisher reports.
"""
from __future__ import annotations

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

from hexapod_ros.contract import QOS, TopicQos

__all__ = ["INFINITE", "DEFAULT_QOS", "contract_qos", "contract_qos_profiles"]

#: an infinite duration as rosbag2 (Jazzy) stores it: RMW_DURATION_INFINITE, {sec: INT64_MAX // 1e9, nsec: rest}
INFINITE = QosTime(9223372036, 854775807)
#: the QoS of a topic that :data:`hexapod_ros.contract.QOS` does not list (reliable, keep last 100, volatile)
DEFAULT_QOS = TopicQos(100)


def contract_qos(topic: str) -> Qos:
    """The rosbags ``Qos`` the project's publishers offer on ``topic`` (:data:`hexapod_ros.contract.QOS`, else
    :data:`DEFAULT_QOS`)."""
    q = QOS.get(topic, DEFAULT_QOS)
    return Qos(history=QosHistory.KEEP_LAST, depth=int(q.depth), reliability=QosReliability.RELIABLE,
               durability=QosDurability.TRANSIENT_LOCAL if q.transient_local else QosDurability.VOLATILE,
               deadline=INFINITE, lifespan=INFINITE, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=INFINITE, avoid_ros_namespace_conventions=False)


def contract_qos_profiles(topic: str, offered=()) -> list:
    """``offered`` (rosbags ``Qos`` profiles) when there are any, else ``[contract_qos(topic)]``: what a bag
    stores, so that no topic of a bag the project writes has ``offered_qos_profiles: []``."""
    offered = list(offered or ())
    return offered if offered else [contract_qos(topic)]
