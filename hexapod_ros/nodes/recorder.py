"""The recorder node: records the contract's topics (and any others asked for) into a rosbag2 MCAP bag.

    ros2 run hexapod_ros recorder --ros-args -p bag:=/data/run_017 -p topics:="[/diagnostics, /hexapod/feedback]"
    python -m hexapod_ros.nodes.recorder --ros-args -p bag:=/data/run_017

The node asks the graph for each wanted topic's type and publishers (polled every ``discovery_period_s`` until a
publisher appears, so publishers may start before or after the recorder), subscribes with ``raw=True`` and the QoS
the publishers offer (:func:`hexapod_ros.nodes.bag_qos.subscription_qos`), and hands each message's wire bytes to a
:class:`hexapod_ros.io.recording_session.RecordingSession` (what is recorded and written, crash safety, a full
disk, the diagnostics' values: see there). Log time = the time of reception: the DDS ``received_timestamp`` of the
message info (system clock, ns) when the RMW provides it, else the node clock when the callback runs.

Ending: SIGINT/SIGTERM (``run_node``) or the ``~/stop`` service (std_srvs/Trigger) finalise the bag; after
``~/stop`` the node keeps running (diagnostics say ``stopped``), a second ``~/stop`` answers success=False. After a
write failure /diagnostics reports ERROR for ``error_linger_s``, then the process exits 1 (``exit_status``).
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter

from hexapod_ros.contract import BAG_NAMESPACE_KEY, DIAGNOSTICS_TOPIC, relative
from hexapod_ros.io.recording_session import RecordingSession, TopicRecord, oserror_text
from hexapod_ros.nodes.bag_qos import import_message_type, subscription_qos
from hexapod_ros.nodes.common import Diagnostics, ParameterError, declare_parameters, follow_period, run_node

try:  # std_srvs ships with ros-jazzy-common-interfaces
    from std_srvs.srv import Trigger
except ImportError:  # pragma: no cover - then ~/stop is not offered; SIGINT/SIGTERM still finalise the bag
    Trigger = None

__all__ = ["RecorderNode", "main"]

PARAMETERS = {
    "bag": ("", "output bag directory (must not exist)"),
    "queue_depth": (1000, "subscription history depth (keep last; at least the publishers' depth is used)"),
    "discovery_period_s": (0.2, "s, how often the graph is polled for the topics still without a publisher"),
    "diagnostics_period_s": (1.0, f"s, period of {DIAGNOSTICS_TOPIC} (> 0)"),
    "chunk_period_s": (0.5, "s: an MCAP chunk is closed and flushed to the OS at most this long after its first "
                            "message (what a SIGKILL can lose)"),
    "chunk_bytes": (1 << 20, "bytes: an MCAP chunk is closed when it grows past this size"),
    "fsync": (True, "fsync the file after each chunk (what a power cut can lose, too)"),
    "error_linger_s": (1.0, "s to keep publishing the ERROR diagnostics after a write failure before exiting 1"),
}

#: (lo excluded, hi, unit[, lo included]) of the numeric parameters: NaN, infinities, zero or absurd values refused
#: (a chunk period is what a SIGKILL may lose: issue 12 asks for about a second at most).
RANGES = {"queue_depth": (0, 1_000_000, "messages"), "discovery_period_s": (0, 60.0, "s"),
          "diagnostics_period_s": (0, 3600.0, "s"), "chunk_period_s": (0, 5.0, "s"),
          "chunk_bytes": (0, 1 << 30, "bytes"), "error_linger_s": (0, 60.0, "s", True)}
#: settable at run time (``ros2 param set``); the rest is read-only
WRITABLE = ("diagnostics_period_s",)


class RecorderNode(Node):
    def __init__(self, **kwargs):
        super().__init__("recorder", **kwargs)
        self.p = declare_parameters(self, PARAMETERS, RANGES, WRITABLE)
        extra = self.declare_parameter(
            "topics", Parameter.Type.STRING_ARRAY,
            ParameterDescriptor(type=ParameterType.PARAMETER_STRING_ARRAY, read_only=True,
                                description="extra topics to record (the four contract topics always are)")).value
        if not self.p["bag"]:
            raise ParameterError("parameter 'bag': the output bag directory is required")
        bag = Path(self.p["bag"])
        if bag.exists():
            raise ParameterError(f"parameter 'bag': {bag} exists already, not overwriting")
        try:
            self.session = RecordingSession(bag, extra, chunk_period_s=self.p["chunk_period_s"],
                                            chunk_bytes=self.p["chunk_bytes"], fsync=self.p["fsync"],
                                            logger=self.get_logger())
        except OSError as exc:
            raise ParameterError(f"parameter 'bag': cannot create {bag}: {oserror_text(exc)}") from None
        self.bag = self.session.bag
        # the bag keeps the contract's names; the namespace they were heard in goes into metadata.yaml
        self.session.writer.set_custom_data(BAG_NAMESPACE_KEY, self.get_namespace())
        self.session.start()
        self._subs_group = ReentrantCallbackGroup()
        graph = MutuallyExclusiveCallbackGroup()
        self._diag = Diagnostics(self, "recorder", "hexapod")
        self._discovery_timer = self.create_timer(self.p["discovery_period_s"], self._discover, callback_group=graph)
        follow_period(self, self.create_timer(self.p["diagnostics_period_s"], self._diagnostics, callback_group=graph))
        self.create_timer(0.1, self._check_failure, callback_group=graph)
        if Trigger is not None:
            self.create_service(Trigger, "~/stop", self._on_stop, callback_group=graph)
        else:
            self.get_logger().warning("std_srvs is not importable: no ~/stop service (SIGINT/SIGTERM finalise)")
        self._discover()
        self.get_logger().info(f"recording {', '.join(self.session.wanted)} into {self.bag}")

    # what cli/run.py, run_node and the tests read
    error = property(lambda self: self.session.error)
    dropped = property(lambda self: self.session.dropped)
    not_written = property(lambda self: self.session.not_written)
    exit_status = property(lambda self: self.session.exit_status)
    state = property(lambda self: self.session.state)

    def counts(self) -> dict:
        return self.session.counts()

    # -------------------------------------------------------------------------------------------- discovery
    def _discover(self) -> None:
        s = self.session
        if s.state != "recording":
            return
        pending = s.pending()
        if not pending:  # not cancelled here: another executor thread may hold it ready ("timer is canceled")
            return
        graph = dict(self.get_topic_names_and_types())
        names = {t: self.resolve_topic_name(relative(t)) for t in pending}  # in this node's namespace
        for t, msgtype in s.discovered(pending, {t: graph[n] for t, n in names.items() if n in graph}):
            qos, offered = subscription_qos(self.get_publishers_info_by_topic(names[t]), self.p["queue_depth"])
            if qos is None:
                continue
            try:
                msg_cls = import_message_type(msgtype)
            except ValueError as exc:
                s.drop(t, exc)
                continue
            rec = s.add_topic(t, msgtype, offered, qos)
            if rec is None:
                if s.failed_at is not None:
                    return
                continue
            rec.sub = self.create_subscription(msg_cls, names[t], self._callback(rec), qos, raw=True,
                                               callback_group=self._subs_group,
                                               event_callbacks=SubscriptionEventCallbacks(
                                                   message_lost=lambda info: s.add_lost(info.total_count_change)))
            heard = "" if names[t] == t else f" heard on {names[t]}"
            self.get_logger().info(f"recording {t}{heard} ({msgtype}, {qos.reliability.name.lower()}, "
                                   f"{qos.durability.name.lower()}, depth {qos.depth})")

    def _callback(self, rec: TopicRecord):
        receive, clock = self.session.receive, self.get_clock()

        def on_message(raw, info):
            t = info.get("received_timestamp", 0) if isinstance(info, dict) else 0
            receive(rec, raw, t or clock.now().nanoseconds)
        return on_message

    # ----------------------------------------------------------------------------------------------- ending
    def finalise(self) -> dict:
        """Stop recording, write everything received, close the bag (metadata.yaml). Idempotent; returns the
        per-topic message counts."""
        s = self.session
        if s.finalised.is_set():
            return s.counts()
        s.state = "finalising"
        self._discovery_timer.cancel()
        for rec in s.topics.values():
            if rec.sub is not None:
                self.destroy_subscription(rec.sub)
                rec.sub = None
        return s.close()

    def _on_stop(self, request, response):
        s = self.session
        if s.finalised.is_set() or s.state != "recording":
            response.success, response.message = False, f"{self.bag}: not recording (already {s.state})"
            return response
        counts = self.finalise()
        response.success = not (s.error or s.not_written)
        response.message = (f"{self.bag}: " + ", ".join(f"{t} {n}" for t, n in counts.items())
                            + (f"; {s.error}" if s.error else ""))
        return response

    def destroy_node(self):
        try:
            self.finalise()
        finally:
            super().destroy_node()

    def _check_failure(self) -> None:
        """After a write failure: stop recording and report ERROR at once, keep reporting it for
        ``error_linger_s``, then shut down (run_node returns ``exit_status``)."""
        s = self.session
        if s.failed_at is None:
            return
        if not s.finalised.is_set():
            self.finalise()
            self._diagnostics()
        elif time.monotonic() - s.failed_at >= self.p["error_linger_s"]:
            self._diagnostics()
            self.get_logger().error(f"exiting {s.exit_status}: {s.error}")
            rclpy.try_shutdown(context=self.context)

    def _diagnostics(self) -> None:
        self._diag.publish(*self.session.diagnostics())


def main(args=None) -> int:
    # SingleThreadedExecutor: the callbacks only queue, the writer thread writes. rclpy's MultiThreadedExecutor was
    # measured here to leave a 10 Hz subscription untaken for up to ~1 s (p99 publish->write 820 ms vs 3 ms).
    return run_node(RecorderNode, args, threads=1)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
