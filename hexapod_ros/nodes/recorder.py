"""The recorder node: records the contract's topics (and any others asked for) into a rosbag2 MCAP bag.

    ros2 run hexapod_ros recorder --ros-args -p bag:=/data/run_017 -p topics:="[/diagnostics, /hexapod/feedback]"
    python -m hexapod_ros.nodes.recorder --ros-args -p bag:=/data/run_017

What it records
    The four topics of CONTRACT.md (``/hexapod/setup``, ``/hexapod/experiment``, ``/hexapod/setpoint``,
    ``/loadcell/wrench``) and its optional v2 topics (``/hexapod/trigger_edge``, ``/hexapod/measured_pose``,
    ``/imu/data``, when something publishes them) always, plus the ``topics`` parameter. Each topic's type is taken from the graph
    (``get_topic_names_and_types``), polled every ``discovery_period_s`` until a publisher appears, so publishers may
    start before or after the recorder. A contract topic found with another type than the contract's is refused
    (logged, not recorded). Types not in the Jazzy typestore or ``hexapod_msgs`` are registered from
    ``<prefix>/share/<pkg>/msg/<Type>.msg`` (prefixes of ``AMENT_PREFIX_PATH`` and the venv).

QoS (like ``ros2 bag record``)
    Reliable, unless some publisher of the topic is best effort; transient local when every publisher of the topic
    offers transient local (latched topics, e.g. ``/hexapod/setup``: the recorder then gets the last message even
    when it was published before the recorder started), volatile otherwise; keep last ``queue_depth`` (at least the
    largest publisher depth). The publishers' offered QoS profiles are stored in ``metadata.yaml``
    (``offered_qos_profiles``, as rosbag2 does) so that replay offers them again.

What is written
    The wire bytes (``raw=True`` subscriptions: the CDR the publisher sent, never re-serialized). Log time =
    the time of reception: the DDS ``received_timestamp`` of the message info (system clock, ns) when the RMW
    provides it, else the node clock when the callback runs. Header stamps are untouched in the messages.
    Callbacks only append to an unbounded queue; a writer thread writes each message through to the MCAP writer
    (``RawBagWriter``, a small ``BagWriter`` subclass).

Surviving a crash
    The writer thread closes the MCAP chunk being filled ``chunk_period_s`` (0.5 s) after its first message, or
    when it passes ``chunk_bytes``, hands it to the OS (and ``fsync`` s it): a SIGKILL loses at most the last
    half-second (plus what was still in the queue). ``metadata.yaml`` exists from the start (topics added as they
    are discovered, ``custom_data: hexapod_ros_state: recording``) and is rewritten whole at close. A bag cut short
    has no MCAP summary: ``read_bag`` (identify, diagnose) rebuilds the index by scanning its chunks and says so;
    ``hexapod-bag recover BAG`` rewrites it as a whole bag.

A full or failing disk
    Any write error (ENOSPC, EIO, ...) stops the recording: the file is cut back to its last complete chunk (no
    half record remains), metadata.yaml says ``failed: <why>``, /diagnostics reports ERROR naming the file and the
    errno, with ``not_written`` (every message received but not in the bag: the unfinished chunk's,
    ``lost_in_failed_chunk``, and all received after); it keeps reporting for ``error_linger_s``, then the process
    exits 1 (``exit_status``, returned by ``run_node``).

Ending
    SIGINT/SIGTERM (``run_node``) or the ``~/stop`` service (std_srvs/Trigger) finalise the bag: the subscriptions
    are destroyed, every message taken so far is written, ``metadata.yaml`` is written. After ``~/stop`` the node
    keeps running (diagnostics say ``stopped``); a second ``~/stop`` answers success=False.

Diagnostics (``/diagnostics``, every ``diagnostics_period_s``)
    per topic message counts (``count:<topic>``), ``queue_depth``, ``bytes_written``, ``messages_written``,
    ``not_written`` (messages taken but not written: 0 unless a write failed; the queue is unbounded),
    ``lost_in_failed_chunk``, ``dropped`` (taken while closing), ``lost`` (messages the RMW says were lost), ``gaps:<topic>`` (SampleBlock ``first_index`` discontinuities seen on the wire), ``malformed:<topic>`` (SampleBlocks
    that do not parse or hold no whole rows: recorded as received, WARN; the reader skips them by name),
    ``refused:<topic>`` (a contract topic published with another type: never recorded, ERROR), ``waiting_for``
    (topics without a publisher yet), ``write_age_ms_p50/p99/max`` (SampleBlocks: time written minus header stamp,
    i.e. the stamp of the first sample, over the last 100,000 blocks; system clock).
"""
from __future__ import annotations

import collections
import errno
import importlib
import os
import queue
import sys
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from hexapod_ros.io.config import ConfigError, check_ranges
from hexapod_ros.io.bags import (CONTRACT_TOPICS, EVENT_TOPIC, EVENT_TYPE, IMU_TOPIC, IMU_TYPE, MEASURED_POSE_TOPIC,
                                 SAMPLE_BLOCK_TYPE, SETPOINT_TOPIC, SETUP_TOPIC, STRING_TYPE, TRIGGER_EDGE_TOPIC,
                                 TRIGGER_EDGE_TYPE, WRENCH_TOPIC, BagError, BagWriter)
from hexapod_ros.nodes.common import ParameterError, declare_parameters, diagnostic_status, run_node

try:  # std_srvs ships with ros-jazzy-common-interfaces
    from std_srvs.srv import Trigger
except ImportError:  # pragma: no cover - then ~/stop is not offered; SIGINT/SIGTERM still finalise the bag
    Trigger = None

__all__ = ["RecorderNode", "RawBagWriter", "import_message_type", "main", "CONTRACT_TYPES"]

CONTRACT_TYPES = {SETUP_TOPIC: STRING_TYPE, EVENT_TOPIC: EVENT_TYPE, SETPOINT_TOPIC: SAMPLE_BLOCK_TYPE,
                  WRENCH_TOPIC: SAMPLE_BLOCK_TYPE,
                  # contract v2, optional: recorded whenever published, refused with another type
                  TRIGGER_EDGE_TOPIC: TRIGGER_EDGE_TYPE, MEASURED_POSE_TOPIC: SAMPLE_BLOCK_TYPE, IMU_TOPIC: IMU_TYPE}
OPTIONAL_TOPICS = (TRIGGER_EDGE_TOPIC, MEASURED_POSE_TOPIC, IMU_TOPIC)

PARAMETERS = {
    "bag": ("", "output bag directory (must not exist)"),
    "queue_depth": (1000, "subscription history depth (keep last; at least the publishers' depth is used)"),
    "discovery_period_s": (0.2, "s, how often the graph is polled for the topics still without a publisher"),
    "diagnostics_period_s": (1.0, "s, period of /diagnostics (> 0)"),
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

EXIT_WRITE_FAILED = 1       # the process's exit status after a write failure (run_node returns exit_status)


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


def _find_msg_text(msgtype: str) -> str | None:
    pkg, kind, name = msgtype.split("/")
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p] + [sys.prefix]
    for pre in prefixes:
        f = Path(pre) / "share" / pkg / kind / f"{name}.msg"
        if f.is_file():
            return f.read_text()
    return None


def _rosbags_qos(profile: QoSProfile):
    """The rosbags ``Qos`` (metadata.yaml ``offered_qos_profiles``) of an rclpy profile."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    def t(d):
        ns = d.nanoseconds
        # rclpy reports "infinite" as 0 or as the RMW's maximum; rosbag2 stores infinite as 0x7fffffff.0xffffffff
        if ns <= 0 or ns >= 0x7FFFFFFF * 10**9:
            return QosTime(0x7FFFFFFF, 0xFFFFFFFF)
        return QosTime(ns // 10**9, ns % 10**9)

    def enum(cls, value):
        try:
            return cls[value.name]
        except KeyError:
            return cls.UNKNOWN

    return Qos(history=enum(QosHistory, profile.history), depth=int(profile.depth),
               reliability=enum(QosReliability, profile.reliability),
               durability=enum(QosDurability, profile.durability), deadline=t(profile.deadline),
               lifespan=t(profile.lifespan), liveliness=enum(QosLiveliness, profile.liveliness),
               liveliness_lease_duration=t(profile.liveliness_lease_duration),
               avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


class RawBagWriter(BagWriter):
    """A :class:`BagWriter` that also writes already serialized CDR messages of any topic and type.

    (What ``bags.BagWriter`` could grow: ``write_raw(topic, msgtype, log_time_ns, raw, offered_qos=())``.)"""

    def add_topic(self, topic: str, msgtype: str, offered_qos=()) -> None:
        """Register ``topic`` of ``msgtype`` (from its .msg text when the typestore lacks it)."""
        if topic in self._connections:
            if self._connections[topic].msgtype != msgtype:
                raise BagError(f"{self.path}: topic {topic} carries {self._connections[topic].msgtype}, cannot "
                               f"record a {msgtype} on it")
            return
        ts = self.typestore
        if msgtype not in ts.types:
            from rosbags.typesys import get_types_from_msg
            text = _find_msg_text(msgtype)
            if text is None:
                raise BagError(f"{self.path}: no message definition for {msgtype} (no share/.../{msgtype}.msg)")
            ts.register(get_types_from_msg(text, msgtype))
        self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=ts,
                                                               offered_qos_profiles=list(offered_qos))
        self.write_metadata()               # a bag cut short still names its topics

    def write_raw(self, topic: str, log_time_ns: int, raw) -> None:
        """Write the CDR bytes ``raw`` of a registered topic at ``log_time_ns``, straight through to the storage
        (no sorting buffer: a recorder's log times arrive in order; MCAP readers sort by log time anyway)."""
        if not self._open:
            raise BagError(f"{self.path}: the writer is not open")
        self._write_now(self._connections[topic], log_time_ns, raw)


def _block_info(raw: bytes) -> tuple[int, int, int] | None:
    """(first_index, samples, stamp_ns) of a SampleBlock's CDR bytes (None when it cannot be parsed)."""
    from hexapod_ros.io import bags
    try:
        parsed = bags._parse_block(raw)          # noqa: SLF001 - the project's one SampleBlock parser
    except Exception:  # noqa: BLE001
        return None
    channels, values = len(parsed[3]), int(parsed[6])
    if not channels or values % channels:
        return None                              # not whole rows: the reader skips it
    return int(parsed[5]), values // channels, int(parsed[0])


class _Topic:
    __slots__ = ("name", "msgtype", "qos", "sub", "count", "bytes", "next_index", "gaps", "malformed")

    def __init__(self, name: str, msgtype: str, qos: QoSProfile):
        self.name, self.msgtype, self.qos = name, msgtype, qos
        self.sub = None
        self.count = 0
        self.bytes = 0
        self.next_index = None
        self.gaps = 0
        self.malformed = 0


class RecorderNode(Node):
    def __init__(self, **kwargs):
        super().__init__("recorder", **kwargs)
        self.p = declare_parameters(self, PARAMETERS)
        extra = self.declare_parameter(
            "topics", Parameter.Type.STRING_ARRAY,
            ParameterDescriptor(type=ParameterType.PARAMETER_STRING_ARRAY, read_only=True,
                                description="extra topics to record (the four contract topics always are)")).value
        if not self.p["bag"]:
            raise ParameterError("parameter 'bag': the output bag directory is required")
        try:
            check_ranges("parameter", self.p, RANGES)
        except ConfigError as exc:
            raise ParameterError(str(exc)) from None
        self.bag = Path(self.p["bag"])
        if self.bag.exists():
            raise ParameterError(f"parameter 'bag': {self.bag} exists already, not overwriting")
        names = list(CONTRACT_TOPICS) + list(OPTIONAL_TOPICS)
        for t in extra or []:
            t = t if t.startswith("/") else "/" + t
            if t not in names:
                names.append(t)
        self.wanted = names
        self.topics: dict[str, _Topic] = {}
        self._lock = threading.Lock()          # counters (held for microseconds by the callbacks)
        self._wlock = threading.Lock()         # the bag writer (held by the writer thread and discovery)
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self.messages_written = 0
        self.bytes_written = 0
        self.dropped = 0
        self.lost = 0
        self.error = ""
        self.state = "recording"
        self.exit_status = 0                   # run_node's exit status: EXIT_WRITE_FAILED after a write failure
        self.not_written = 0                   # messages received but not in the bag (after a write failure)
        self.refused: dict[str, str] = {}      # contract topics of the wrong type (never recorded): why
        self.lost_in_chunk = 0                 # of which in the chunk that failed
        self._failed_at = None                 # monotonic time of the write failure
        self._closed = False
        self.write_ages_ns: collections.deque = collections.deque(maxlen=100_000)
        self._writer = RawBagWriter(self.bag)
        try:
            self._writer.open()
        except OSError as exc:
            raise ParameterError(f"parameter 'bag': cannot create {self.bag}: {_oserror(exc)}") from None
        self._thread = threading.Thread(target=self._write_loop, name="recorder-writer", daemon=True)
        self._thread.start()
        self._finalised = threading.Event()
        self._subs_group = ReentrantCallbackGroup()
        graph = MutuallyExclusiveCallbackGroup()
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._discovery_timer = self.create_timer(self.p["discovery_period_s"], self._discover, callback_group=graph)
        self.create_timer(self.p["diagnostics_period_s"], self._diagnostics, callback_group=graph)
        self.create_timer(0.1, self._check_failure, callback_group=graph)
        if Trigger is not None:
            self.create_service(Trigger, "~/stop", self._on_stop, callback_group=graph)
        else:
            self.get_logger().warning("std_srvs is not importable: no ~/stop service (SIGINT/SIGTERM finalise)")
        self._discover()
        self.get_logger().info(f"recording {', '.join(names)} into {self.bag}")

    # -------------------------------------------------------------------------------------------- discovery
    def _qos_for(self, topic: str):
        """(subscription QoS, the publishers' offered profiles) of a topic, or (None, []) without publishers."""
        pubs = self.get_publishers_info_by_topic(topic)
        if not pubs:
            return None, []
        profiles = [p.qos_profile for p in pubs]
        reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in profiles)
        latched = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in profiles)
        depth = max([self.p["queue_depth"]] + [int(q.depth) for q in profiles])
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                          reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE), \
            profiles

    def _discover(self) -> None:
        if self.state != "recording":
            return
        pending = [t for t in self.wanted if t not in self.topics]
        if not pending:
            self._discovery_timer.cancel()
            return
        graph = dict(self.get_topic_names_and_types())
        for t in pending:
            types = graph.get(t)
            if not types:
                continue
            if len(types) > 1:
                self.get_logger().warning(f"{t} has several types {types}: recording {types[0]}")
            msgtype = types[0]
            want = CONTRACT_TYPES.get(t)
            if want is not None and msgtype != want:
                why = f"{t} carries {msgtype}, the contract says {want}: not recorded"
                self.get_logger().error(why)
                self.wanted.remove(t)
                with self._lock:
                    self.refused[t] = why       # /diagnostics ERROR: the bag will lack a contract topic
                continue
            qos, offered = self._qos_for(t)
            if qos is None:
                continue
            try:
                msg_cls = import_message_type(msgtype)
                with self._wlock:
                    self._writer.add_topic(t, msgtype, [_rosbags_qos(q) for q in offered])
            except OSError as exc:          # metadata.yaml could not be rewritten: the disk is full or failing
                self._fail(exc, self.bag / "metadata.yaml")
                return
            except (ValueError, BagError) as exc:
                self.get_logger().error(f"{t}: {exc}: not recorded")
                self.wanted.remove(t)
                continue
            rec = _Topic(t, msgtype, qos)
            self.topics[t] = rec
            rec.sub = self.create_subscription(msg_cls, t, self._callback(rec), qos, raw=True,
                                               callback_group=self._subs_group,
                                               event_callbacks=self._events())
            self.get_logger().info(f"recording {t} ({msgtype}, {qos.reliability.name.lower()}, "
                                   f"{qos.durability.name.lower()}, depth {qos.depth})")

    def _events(self):
        from rclpy.event_handler import SubscriptionEventCallbacks

        def lost(info):
            with self._lock:
                self.lost += int(info.total_count_change)
        return SubscriptionEventCallbacks(message_lost=lost)

    def _callback(self, rec: _Topic):
        put = self._queue.put
        clock = self.get_clock()
        block = rec.msgtype == SAMPLE_BLOCK_TYPE
        lock = self._lock

        def on_message(raw, info):
            t = info.get("received_timestamp", 0) if isinstance(info, dict) else 0
            if not t:
                t = clock.now().nanoseconds
            with lock:
                if self._closed:            # after finalise(): cannot be written any more
                    self.dropped += 1
                    return
                rec.count += 1
                rec.bytes += len(raw)
                stamp = 0
                if block:
                    fi = _block_info(raw)
                    if fi is None:
                        rec.malformed += 1      # recorded as received (the reader skips it, naming it)
                    else:
                        if rec.next_index is not None and fi[0] != rec.next_index:
                            rec.gaps += 1
                        rec.next_index = fi[0] + fi[1]
                        stamp = fi[2]
                put((rec.name, t, raw, stamp))
        return on_message

    # ----------------------------------------------------------------------------------------------- writer
    def _write_loop(self) -> None:
        """Write each message; close the chunk (``sync``) when it is ``chunk_period_s`` old or ``chunk_bytes``
        big, also while no message comes. After a write failure, count what could not be written."""
        get = self._queue.get
        period, limit, fsync = self.p["chunk_period_s"], self.p["chunk_bytes"], self.p["fsync"]
        w = self._writer
        opened = None                      # monotonic time of the first message of the chunk being filled
        while True:
            timeout = None if opened is None else max(opened + period - time.monotonic(), 0.0)
            try:
                item = get(timeout=timeout)
            except queue.Empty:
                item = ()
            if item is None:
                break
            if self._failed_at is not None:
                if item:
                    with self._lock:
                        self.not_written += 1
                continue
            writing = bool(item)               # a message taken but not yet counted as written
            try:
                if item:
                    topic, t, raw, stamp = item
                    with self._wlock:
                        w.write_raw(topic, t, raw)
                    writing = False
                    now = time.time_ns()
                    with self._lock:
                        self.messages_written += 1
                        self.bytes_written += len(raw)
                        if stamp:
                            self.write_ages_ns.append(now - stamp)
                    if opened is None:
                        opened = time.monotonic()
                if opened is not None and (time.monotonic() - opened >= period or w.pending_chunk_bytes >= limit):
                    with self._wlock:
                        w.sync(fsync)
                    opened = None
            except Exception as exc:  # noqa: BLE001 - a full disk must not kill the callbacks: stop and say so
                self._fail(exc, w.mcap_path, int(writing))
        if self._failed_at is None and opened is not None:
            try:
                with self._wlock:
                    w.sync(fsync)
            except Exception as exc:  # noqa: BLE001
                self._fail(exc, w.mcap_path)

    def _fail(self, exc: Exception, where: Path, taken: int = 0) -> None:
        """A write failed (ENOSPC, EIO, ...): the messages of the unfinished chunk are lost, nothing more is
        written; the bag is cut back to its last complete chunk, ERROR is reported and the node exits 1."""
        with self._lock:
            if self._failed_at is not None:
                return
            written = self._writer.unsynced_messages if self._writer._open else 0   # noqa: SLF001
            lost = written + taken
            self.lost_in_chunk = lost
            self.not_written += lost
            self.messages_written -= written
            self.bytes_written -= self._writer.unsynced_bytes
            self.error = f"{where}: write failed: {_oserror(exc)}"
            self.exit_status = EXIT_WRITE_FAILED
            self._failed_at = time.monotonic()
        with self._wlock:
            self._writer.abandon(_oserror(exc))
        self.get_logger().error(f"{self.error}: recording stopped; the bag is cut back to its last complete chunk "
                                f"({self._writer.synced_bytes} bytes); {lost} messages of the unfinished chunk lost")

    def finalise(self) -> dict:
        """Stop recording, write everything received, close the bag (metadata.yaml). Idempotent; returns the
        per-topic message counts."""
        if self._finalised.is_set():
            return self.counts()
        self.state = "finalising"
        self._discovery_timer.cancel()
        for rec in self.topics.values():
            if rec.sub is not None:
                self.destroy_subscription(rec.sub)
                rec.sub = None
        with self._lock:
            self._closed = True
            self._queue.put(None)
        self._thread.join()
        with self._wlock:
            if self._failed_at is None:
                try:
                    self._writer.close(fsync=self.p["fsync"])
                except Exception as exc:  # noqa: BLE001 - the summary did not fit: the chunks are still readable
                    self.error = f"{self._writer.mcap_path}: closing the bag failed: {_oserror(exc)}"
                    self.exit_status = EXIT_WRITE_FAILED
                    self._writer.abandon(_oserror(exc))
        with self._lock:
            self.not_written += self.dropped
            self.dropped = 0
        self.state = "failed" if self.exit_status else "stopped"
        self._finalised.set()
        counts = self.counts()
        msg = (f"{self.bag}: {self.messages_written} messages, {self.bytes_written} bytes "
               f"({', '.join(f'{t} {n}' for t, n in counts.items()) or 'no topics'}), "
               f"not written {self.not_written}"
               + (f" ({self.lost_in_chunk} in the chunk that failed, {self.not_written - self.lost_in_chunk} "
                  "received after)" if self._failed_at is not None else ""))
        if self.error or self.not_written:
            self.get_logger().error(msg + f"; {self.error}")
        else:
            self.get_logger().info("bag closed: " + msg)
        return counts

    def counts(self) -> dict:
        with self._lock:
            return {t: r.count for t, r in self.topics.items()}

    def _on_stop(self, request, response):
        if self._finalised.is_set() or self.state != "recording":
            response.success, response.message = False, f"{self.bag}: not recording (already {self.state})"
            return response
        counts = self.finalise()
        response.success = not (self.error or self.not_written)
        response.message = (f"{self.bag}: " + ", ".join(f"{t} {n}" for t, n in counts.items())
                            + (f"; {self.error}" if self.error else ""))
        return response

    def destroy_node(self):
        try:
            self.finalise()
        finally:
            super().destroy_node()

    def _check_failure(self) -> None:
        """After a write failure: stop recording and report ERROR at once, keep reporting it for
        ``error_linger_s``, then shut down (run_node returns ``exit_status``)."""
        if self._failed_at is None:
            return
        if not self._finalised.is_set():
            self.finalise()
            self._diagnostics()
        elif time.monotonic() - self._failed_at >= self.p["error_linger_s"]:
            self._diagnostics()
            self.get_logger().error(f"exiting {self.exit_status}: {self.error}")
            rclpy.try_shutdown(context=self.context)

    # ------------------------------------------------------------------------------------------ diagnostics
    def _diagnostics(self) -> None:
        with self._lock:
            values = {f"count:{t}": r.count for t, r in self.topics.items()}
            values.update({f"gaps:{t}": r.gaps for t, r in self.topics.items() if r.msgtype == SAMPLE_BLOCK_TYPE})
            values.update({f"malformed:{t}": r.malformed for t, r in self.topics.items() if r.malformed})
            values.update({f"refused:{t}": why for t, why in self.refused.items()})
            values.update(queue_depth=self._queue.qsize(),
                          messages_written=self.messages_written, bytes_written=self.bytes_written,
                          dropped=self.dropped, not_written=self.not_written + self.dropped,
                          lost_in_failed_chunk=self.lost_in_chunk, lost=self.lost, state=self.state,
                          bag=str(self.bag),
                          waiting_for=[t for t in self.wanted if t not in self.topics and t not in OPTIONAL_TOPICS])
            bad = self.error or self.lost or any(r.gaps or r.malformed for r in self.topics.values())
            # an optional v2 topic of the wrong type is left out (WARN); a required one makes the bag unusable
            failed = bool(self.error or self.dropped or self.not_written
                          or any(t not in OPTIONAL_TOPICS for t in self.refused))
            bad = bad or bool(self.refused)
            refused = list(self.refused.values())
            ages = np.asarray(self.write_ages_ns, dtype=np.float64) * 1e-6
        if ages.size:
            values.update(write_age_ms_p50=round(float(np.median(ages)), 3),
                          write_age_ms_p99=round(float(np.percentile(ages, 99)), 3),
                          write_age_ms_max=round(float(ages.max()), 3))
        level = "ERROR" if failed else ("WARN" if bad else "OK")
        message = f"{self.state}: {values['messages_written']} messages written"
        if self.error:
            message = (f"{self.error}; {self.state}: {values['not_written']} messages not written "
                       f"({self.lost_in_chunk} in the chunk that failed)")
        elif refused:
            message = f"{'; '.join(refused)}; {message}"
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [diagnostic_status("recorder", "hexapod", level, message, values)]
        self._diag_pub.publish(arr)


def _oserror(exc: Exception) -> str:
    """``No space left on device (ENOSPC)`` for an OSError, ``Type: text`` otherwise."""
    if isinstance(exc, OSError) and exc.errno:
        return f"{exc.strerror or os.strerror(exc.errno)} ({errno.errorcode.get(exc.errno, exc.errno)})"
    return f"{type(exc).__name__}: {exc}"


def main(args=None) -> int:
    # SingleThreadedExecutor: the callbacks only queue, the writer thread writes. rclpy's MultiThreadedExecutor was
    # measured here to leave a 10 Hz subscription untaken for up to ~1 s (p99 publish->write 820 ms vs 3 ms).
    return run_node(RecorderNode, args, threads=1)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
