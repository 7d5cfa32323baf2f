"""What the recorder and the replay node share on the rclpy side: message classes by type name and the QoS of a
recorded topic (like ``ros2 bag record`` and ``ros2 bag play``).

- :func:`subscription_qos` (recording): reliable unless some publisher of the topic is best effort; transient local
  when every publisher offers transient local (latched topics, e.g. ``/hexapod/setup``: the recorder then gets the
  last message even when it was published before the recorder started), volatile otherwise; keep last ``depth``
  (at least the largest publisher depth).
- :func:`publisher_qos` (replay): from the offered profiles stored in the bag's metadata (reliable unless one was
  best effort; transient local when all were, and always for ``/hexapod/setup``), keep last ``max(depth,
  recorded depth)``.
"""
from __future__ import annotations

import importlib

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import QosDurability, QosReliability

from hexapod_ros.contract import SETUP_TOPIC

__all__ = ["import_message_type", "subscription_qos", "publisher_qos"]


def import_message_type(msgtype: str):
    """The rclpy message class of ``pkg/msg/Type`` (e.g. ``hexapod_msgs/msg/SampleBlock``)."""
    parts = msgtype.split("/")
    if len(parts) != 3:
        raise ValueError(f"not a message type name: {msgtype!r} (expected pkg/msg/Type)")
    pkg, kind, name = parts
    try:
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"message type {msgtype} is not importable here: {exc}") from None


def subscription_qos(publishers, depth: int):
    """``(subscription QoSProfile, the publishers' offered profiles)`` of a topic from its publishers' info
    (``get_publishers_info_by_topic``), or ``(None, [])`` without publishers."""
    if not publishers:
        return None, []
    profiles = [p.qos_profile for p in publishers]
    reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in profiles)
    latched = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in profiles)
    depth = max([int(depth)] + [int(q.depth) for q in profiles])
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE), \
        profiles


def publisher_qos(topic: str, offered, depth: int) -> QoSProfile:
    """The replay publisher's QoSProfile of ``topic`` from its recorded offered profiles (rosbags ``Qos``)."""
    offered = list(offered or [])
    best_effort = any(q.reliability == QosReliability.BEST_EFFORT for q in offered)
    latched = topic == SETUP_TOPIC or (offered and all(q.durability == QosDurability.TRANSIENT_LOCAL
                                                       for q in offered))
    depth = max([int(depth)] + [int(q.depth) for q in offered])
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
