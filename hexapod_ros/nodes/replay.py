"""The replay node: publishes a recorded bag back onto the graph, as ``ros2 bag play`` would.

    ros2 run hexapod_ros replay --ros-args -p bag:=/data/run_017 -p rate:=2.0
    hexapod-replay /data/run_017 --rate 0 --topics /loadcell/wrench      (the same, from hexapod_ros.cli.replay)

The stored CDR bytes are published as they are (``Publisher.publish(bytes)``, i.e. ``publish_raw``): nothing is
deserialized or re-stamped, so the header stamps are the recorded ones. Messages go out in log-time order; message k
is due ``(log_time_k - log_time_0) / rate`` after the start (``rate`` 0: as fast as possible). QoS per topic: the
offered QoS profiles stored in the bag's metadata (reliable unless one was best effort; transient local when all
were, and always for ``/hexapod/setup``), keep last ``max(depth, queue_depth)``; with no profile stored (an old
simulated bag), the contract's (:func:`hexapod_ros.io.bags.contract_qos`). A transient-local topic keeps its last
messages for late subscribers while the node lives (:func:`hexapod_ros.nodes.bag_qos.publisher_qos`). Before
exiting, the node waits (``ack_timeout_s``) until every reliable message was acknowledged by the subscribers. Topics
go out relative to the node's namespace. A bag directory named ``*.bag`` (the old names) is read through its ``.mcap``.
"""
from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter

from hexapod_ros.contract import relative
from hexapod_ros.io.bags import BagError, contract_qos_profiles, open_reader, typestore
from hexapod_ros.nodes.bag_qos import import_message_type, publisher_qos
from hexapod_ros.nodes.common import ParameterError, declare_parameters

__all__ = ["ReplayNode", "ReplayStats", "open_bag", "main"]

PARAMETERS = {
    "bag": ("", "bag directory (with metadata.yaml) or .mcap file to replay"),
    "rate": (1.0, "playback rate: 1.0 = recorded timing, 2.0 = twice as fast, 0.0 = as fast as possible"),
    "loop": (False, "play the bag again and again until interrupted"),
    "delay_s": (0.0, "s to wait before the first message (after wait_subscribers_s)"),
    "wait_subscribers_s": (0.0, "s to wait at most until every replayed topic has a subscriber (0 = do not wait)"),
    "queue_depth": (1000, "publisher history depth (keep last; at least the recorded depth)"),
    "ack_timeout_s": (5.0, "s to wait at the end for the reliable subscribers to acknowledge everything"),
    "progress": (False, "print the progress on stderr every second"),
}

#: (lo, hi, unit, lo included) of the numeric parameters: NaN, infinities and negative values refused.
RANGES = {"rate": (0, 1000.0, "(0 = as fast as possible)", True), "delay_s": (0, 3600.0, "s", True),
          "wait_subscribers_s": (0, 3600.0, "s", True), "queue_depth": (0, 1_000_000, "messages"),
          "ack_timeout_s": (0, 3600.0, "s", True)}


@dataclass
class ReplayStats:
    published: int = 0          # messages published (all loops)
    total: int = 0              # messages of the selected topics in the bag (one loop)
    loops: int = 0              # complete passes
    interrupted: bool = False
    elapsed_s: float = 0.0


def open_bag(path):
    """An opened reader on a bag directory or .mcap, as ``read_bag`` opens it (``bags.open_reader``: a bag cut
    short is read up to its last complete chunk, with a warning on stderr); :class:`BagError` naming the bag
    otherwise."""
    reader, warnings = open_reader(path, typestore())
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    return reader


class ReplayNode(Node):
    """Opens the bag and creates the publishers at construction (a bad bag raises :class:`BagError`); :meth:`play`
    publishes."""

    def __init__(self, **kwargs):
        super().__init__("replay", **kwargs)
        self.p = declare_parameters(self, PARAMETERS, RANGES)
        wanted = self.declare_parameter(
            "topics", Parameter.Type.STRING_ARRAY,
            ParameterDescriptor(type=ParameterType.PARAMETER_STRING_ARRAY, read_only=True,
                                description="topics to replay (default: all of the bag)")).value or []
        if not self.p["bag"]:
            raise ParameterError("parameter 'bag': the bag to replay is required")
        self.reader = open_bag(self.p["bag"])
        self.where = str(self.reader.paths[0]) if hasattr(self.reader, "paths") else self.p["bag"]
        wanted = [t if t.startswith("/") else "/" + t for t in wanted]
        have = {c.topic for c in self.reader.connections}
        missing = [t for t in wanted if t not in have]
        if missing:
            self.reader.close()
            raise BagError(f"{self.p['bag']}: no topic {', '.join(missing)} in the bag (it has "
                           f"{', '.join(sorted(have)) or 'none'})")
        self.connections = []
        self.publishers_by_topic = {}
        for c in self.reader.connections:
            if wanted and c.topic not in wanted:
                continue
            if c.topic not in self.publishers_by_topic:
                try:
                    cls = import_message_type(c.msgtype)
                except ValueError as exc:
                    self.get_logger().warning(f"{c.topic}: {exc}: not replayed")
                    continue
                offered = getattr(getattr(c, "ext", None), "offered_qos_profiles", None)
                qos = publisher_qos(c.topic, contract_qos_profiles(c.topic, offered), self.p["queue_depth"])
                self.publishers_by_topic[c.topic] = self.create_publisher(cls, relative(c.topic), qos)
            self.connections.append(c)
        if not self.connections:
            self.reader.close()
            raise BagError(f"{self.p['bag']}: nothing to replay (no topic with an importable type)")
        self.stats = ReplayStats(total=sum(c.msgcount for c in self.connections))
        self.stop_event = threading.Event()

    def _wait(self, seconds: float) -> bool:
        """Sleep, True when interrupted."""
        return self.stop_event.wait(seconds) if seconds > 0 else self.stop_event.is_set()

    def _ok(self) -> bool:
        return not self.stop_event.is_set() and self.context.ok()

    def play(self, progress=None) -> ReplayStats:
        """Publish the bag (again and again with ``loop``); ``progress(stats)`` is called about every second."""
        st = self.stats
        t_start = time.monotonic()
        if self.p["wait_subscribers_s"] > 0:
            deadline = t_start + self.p["wait_subscribers_s"]
            while self._ok() and time.monotonic() < deadline and \
                    any(p.get_subscription_count() == 0 for p in self.publishers_by_topic.values()):
                self._wait(0.02)
        self._wait(self.p["delay_s"])
        rate = float(self.p["rate"])
        next_report = time.monotonic() + 1.0
        while self._ok():
            t0_wall, t0_log = time.monotonic(), None
            for conn, t_log, raw in self.reader.messages(connections=self.connections):
                if t0_log is None:
                    t0_log = t_log
                if rate > 0:
                    due = t0_wall + (t_log - t0_log) * 1e-9 / rate
                    while self._ok():
                        left = due - time.monotonic()
                        if left <= 0:
                            break
                        self._wait(min(left, 0.1))
                if not self._ok():
                    break
                self.publishers_by_topic[conn.topic].publish(bytes(raw))
                st.published += 1
                if progress is not None and time.monotonic() >= next_report:
                    next_report += 1.0
                    st.elapsed_s = time.monotonic() - t_start
                    progress(st)
            else:
                st.loops += 1
                if not self.p["loop"]:
                    break
        st.interrupted = st.loops == 0          # stopped before the end of the first pass
        timeout = Duration(nanoseconds=int(self.p["ack_timeout_s"] * 1e9))
        for p in self.publishers_by_topic.values():
            if self.context.ok():
                p.wait_for_all_acked(timeout)
        st.elapsed_s = time.monotonic() - t_start
        if progress is not None:
            progress(st)
        return st

    def destroy_node(self):
        try:
            self.reader.close()
        except Exception:  # noqa: BLE001
            pass
        super().destroy_node()


def _progress_line(st: ReplayStats) -> None:
    done = st.published - st.loops * st.total
    n_pass = st.loops + 1
    if done == 0 and st.loops:
        done, n_pass = st.total, st.loops
    pct = 100.0 * done / st.total if st.total else 100.0
    print(f"replay: {st.published} messages published ({pct:.0f} % of pass {n_pass}), {st.elapsed_s:.1f} s",
          file=sys.stderr, flush=True)


def run_replay(args=None, parameter_overrides=None, *, name="replay") -> int:
    """Init rclpy, replay, shut down. 0 done (or interrupted with ``loop``), 2 bad bag or parameters, 130
    interrupted before the end of a pass."""
    rclpy.init(args=args)
    node = None
    try:
        try:
            node = ReplayNode(parameter_overrides=parameter_overrides or [])
        except (BagError, ParameterError) as exc:
            print(f"{name}: error: {exc}", file=sys.stderr)
            return 2
        progress = _progress_line if node.p["progress"] else None
        try:
            st = node.play(progress)
        except KeyboardInterrupt:
            return 130
        print(f"{name}: {node.where}: published {st.published} messages on {len(node.publishers_by_topic)} "
              f"topics in {st.elapsed_s:.2f} s" + (" (interrupted)" if st.interrupted else ""), file=sys.stderr)
        return 130 if st.interrupted else 0
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def main(args=None) -> int:
    return run_replay(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
