"""The recorder's bookkeeping without ROS: which topics, what was taken and written, a failing disk, diagnostics.

:class:`RecordingSession` is what ``hexapod_ros.nodes.recorder`` wires to its subscriptions (the node only asks the
graph, subscribes and publishes /diagnostics).

What it records
    The four topics of CONTRACT.md (``/hexapod/setup``, ``/hexapod/experiment``, ``/hexapod/setpoint``,
    ``/loadcell/wrench``) and its optional v2 topics (``/hexapod/trigger_edge``, ``/hexapod/measured_pose``,
    ``/imu/data``, when something publishes them) always, plus the extra topics asked for. A contract topic found
    with another type than the contract's is refused (never recorded). Types not in the Jazzy typestore or
    ``hexapod_msgs`` are registered from ``<prefix>/share/<pkg>/msg/<Type>.msg`` (:class:`RawBagWriter`). The
    publishers' offered QoS profiles are stored in ``metadata.yaml`` (``offered_qos_profiles``, as rosbag2 does:
    :func:`offered_qos`; the contract's when none is known, :func:`hexapod_ros.io.bags.contract_qos`) so that replay
    offers them again (``/hexapod/setup`` latched).

What is written
    The wire bytes (the CDR the publisher sent, never re-serialized), at the log time the node gives (the time of
    reception). :meth:`RecordingSession.receive` only counts and appends to an unbounded queue; a writer thread
    (:meth:`RecordingSession.write_loop`) writes each message through to the MCAP writer.

Surviving a crash
    The writer thread closes the MCAP chunk being filled ``chunk_period_s`` after its first message, or when it
    passes ``chunk_bytes``, hands it to the OS (and ``fsync`` s it): a SIGKILL loses at most that long (plus what was
    still in the queue). ``metadata.yaml`` exists from the start (topics added as they are discovered,
    ``custom_data: hexapod_ros_state: recording``) and is rewritten whole at close. A bag cut short has no MCAP
    summary: ``read_bag`` rebuilds the index by scanning its chunks; ``hexapod-bag recover BAG`` rewrites it whole.

A full or failing disk
    Any write error (ENOSPC, EIO, ...) stops the recording (:meth:`RecordingSession.fail`): the file is cut back to
    its last complete chunk (no half record remains), metadata.yaml says ``failed: <why>``, the diagnostics report
    ERROR naming the file and the errno, with ``not_written`` (every message received but not in the bag: the
    unfinished chunk's, ``lost_in_failed_chunk``, and all received after); ``exit_status`` becomes
    :data:`EXIT_WRITE_FAILED`.

Diagnostics (:meth:`RecordingSession.diagnostics`)
    per topic message counts (``count:<topic>``), ``queue_depth``, ``bytes_written``, ``messages_written``,
    ``not_written`` (messages taken but not written: 0 unless a write failed; the queue is unbounded),
    ``lost_in_failed_chunk``, ``dropped`` (taken while closing), ``lost`` (messages the RMW says were lost),
    ``gaps:<topic>`` (SampleBlock ``first_index`` discontinuities seen on the wire, :class:`GapCounter`),
    ``malformed:<topic>`` (SampleBlocks that do not parse or hold no whole rows: recorded as received, WARN; the
    reader skips them by name), ``refused:<topic>`` (a contract topic published with another type: never recorded,
    ERROR; WARN for an optional one), ``waiting_for`` (topics without a publisher yet), ``write_age_ms_p50/p99/max``
    (SampleBlocks: time written minus header stamp, i.e. the stamp of the first sample, over the last 100,000
    blocks; system clock).
"""
from __future__ import annotations

import collections
import errno
import logging
import os
import queue
import threading
import time
from pathlib import Path

import numpy as np
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

from hexapod_ros.contract import (CONTRACT_TOPICS, IMU_TOPIC, MEASURED_POSE_TOPIC, SAMPLE_BLOCK_TYPE,
                                  TOPIC_TYPES, TRIGGER_EDGE_TOPIC)
from hexapod_ros.core.sample_gaps import GapCounter
from hexapod_ros.io.bags import INFINITE, BagError, RawBagWriter, sample_block_info

__all__ = ["RecordingSession", "TopicRecord", "CONTRACT_TYPES", "OPTIONAL_TOPICS", "EXIT_WRITE_FAILED",
           "recorded_topics", "offered_qos", "oserror_text"]

#: optional (contract v2): recorded whenever published, refused with another type
OPTIONAL_TOPICS = (TRIGGER_EDGE_TOPIC, MEASURED_POSE_TOPIC, IMU_TOPIC)
#: the type of each topic the recorder always records (another type on the graph: refused)
CONTRACT_TYPES = {t: TOPIC_TYPES[t] for t in CONTRACT_TOPICS + OPTIONAL_TOPICS}

EXIT_WRITE_FAILED = 1       # the process's exit status after a write failure (run_node returns exit_status)

_INFINITE = INFINITE          # as rosbag2 (Jazzy) stores an infinite duration: RMW_DURATION_INFINITE


def recorded_topics(extra=()) -> list[str]:
    """The contract topics, the optional ones, then the ``extra`` topics (a leading ``/`` added, no repeats)."""
    names = list(CONTRACT_TOPICS) + list(OPTIONAL_TOPICS)
    for t in extra or []:
        t = t if t.startswith("/") else "/" + t
        if t not in names:
            names.append(t)
    return names


def offered_qos(profile) -> Qos:
    """The rosbags ``Qos`` (metadata.yaml ``offered_qos_profiles``) of an rclpy QoS profile (read by attribute:
    ``history``, ``reliability``, ``durability``, ``liveliness`` enums by name, durations with ``nanoseconds``)."""
    def t(d):
        ns = d.nanoseconds
        # rclpy reports "infinite" as 0 or as the RMW's maximum (Foxy's Fast DDS: 0x7fffffff.0xffffffff s);
        # rosbag2 (Jazzy) stores it as RMW_DURATION_INFINITE, 9223372036.854775807 s
        if ns <= 0 or ns >= 0x7FFFFFFF * 10**9:
            return _INFINITE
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


def oserror_text(exc: Exception) -> str:
    """``No space left on device (ENOSPC)`` for an OSError, ``Type: text`` otherwise."""
    if isinstance(exc, OSError) and exc.errno:
        return f"{exc.strerror or os.strerror(exc.errno)} ({errno.errorcode.get(exc.errno, exc.errno)})"
    return f"{type(exc).__name__}: {exc}"


class TopicRecord:
    """One recorded topic: its type, the node's subscription (``sub``, opaque here), the messages and bytes taken,
    and for a SampleBlock topic its ``first_index`` gaps (:class:`GapCounter`) and malformed blocks."""
    __slots__ = ("name", "msgtype", "qos", "sub", "count", "bytes", "blocks", "malformed")

    def __init__(self, name: str, msgtype: str, qos=None):
        self.name, self.msgtype, self.qos = name, msgtype, qos
        self.sub = None
        self.count = 0
        self.bytes = 0
        self.blocks = GapCounter() if msgtype == SAMPLE_BLOCK_TYPE else None
        self.malformed = 0

    @property
    def gaps(self) -> int:
        return self.blocks.gaps if self.blocks is not None else 0

    def take(self, raw) -> int:
        """Count one message; a SampleBlock's stamp (ns, 0 for another type or a malformed block)."""
        self.count += 1
        self.bytes += len(raw)
        if self.blocks is None:
            return 0
        info = sample_block_info(raw)
        if info is None:
            self.malformed += 1             # recorded as received (the reader skips it, naming it)
            return 0
        self.blocks.push(info[0], info[1])
        return info[2]


class RecordingSession:
    """The bag being recorded (a :class:`RawBagWriter` opened at once: an ``OSError`` if it cannot be created),
    the topics, the counters and the writer thread (:meth:`start`). Thread-safe: ``receive`` runs in the
    subscriptions' callbacks, ``write_loop`` in its own thread, the rest in the node's graph callbacks."""

    def __init__(self, bag, extra_topics=(), *, chunk_period_s: float = 0.5, chunk_bytes: int = 1 << 20,
                 fsync: bool = True, logger=None):
        self.bag = Path(bag)
        self.chunk_period_s, self.chunk_bytes, self.fsync = float(chunk_period_s), int(chunk_bytes), bool(fsync)
        self.log = logger if logger is not None else logging.getLogger("recorder")
        self.wanted = recorded_topics(extra_topics)
        self.topics: dict[str, TopicRecord] = {}
        self.lock = threading.Lock()           # counters (held for microseconds by the callbacks)
        self.wlock = threading.Lock()          # the bag writer (held by the writer thread and discovery)
        self.queue: queue.SimpleQueue = queue.SimpleQueue()
        self.messages_written = 0
        self.bytes_written = 0
        self.dropped = 0
        self.lost = 0
        self.error = ""
        self.state = "recording"
        self.exit_status = 0                   # EXIT_WRITE_FAILED after a write failure
        self.not_written = 0                   # messages received but not in the bag (after a write failure)
        self.refused: dict[str, str] = {}      # contract topics of the wrong type (never recorded): why
        self.lost_in_chunk = 0                 # of which in the chunk that failed
        self.failed_at = None                  # monotonic time of the write failure
        self.closed = False
        self.write_ages_ns: collections.deque = collections.deque(maxlen=100_000)
        self.finalised = threading.Event()
        self.writer = RawBagWriter(self.bag)
        self.writer.open()
        self._thread = threading.Thread(target=self.write_loop, name="recorder-writer", daemon=True)

    def start(self) -> None:
        self._thread.start()

    # ------------------------------------------------------------------------------------------------ topics
    def pending(self) -> list[str]:
        """The wanted topics not recorded yet."""
        return [t for t in self.wanted if t not in self.topics]

    def discovered(self, pending, graph: dict):
        """``(topic, msgtype)`` of the ``pending`` topics that ``graph`` (``{topic: [types]}``) has; a contract
        topic of another type is refused here (logged, left out of ``wanted``, reported by the diagnostics)."""
        for t in pending:
            types = graph.get(t)
            if not types:
                continue
            if len(types) > 1:
                self.log.warning(f"{t} has several types {types}: recording {types[0]}")
            msgtype = types[0]
            want = CONTRACT_TYPES.get(t)
            if want is not None and msgtype != want:
                why = f"{t} carries {msgtype}, the contract says {want}: not recorded"
                self.log.error(why)
                self.wanted.remove(t)
                with self.lock:
                    self.refused[t] = why       # diagnostics ERROR: the bag will lack a contract topic
                continue
            yield t, msgtype

    def drop(self, topic: str, why) -> None:
        """Give up a topic that cannot be recorded (its type not importable, no definition)."""
        self.log.error(f"{topic}: {why}: not recorded")
        self.wanted.remove(topic)

    def add_topic(self, topic: str, msgtype: str, offered=(), qos=None) -> TopicRecord | None:
        """Register ``topic`` in the bag with the publishers' ``offered`` rclpy profiles; None when it cannot be
        (dropped, or the disk failed: :meth:`fail` was called)."""
        try:
            with self.wlock:
                self.writer.add_topic(topic, msgtype, [offered_qos(q) for q in offered])
        except OSError as exc:              # metadata.yaml could not be rewritten: the disk is full or failing
            self.fail(exc, self.bag / "metadata.yaml")
            return None
        except (ValueError, BagError) as exc:
            self.drop(topic, exc)
            return None
        rec = TopicRecord(topic, msgtype, qos)
        self.topics[topic] = rec
        return rec

    # -------------------------------------------------------------------------------------------- receiving
    def receive(self, rec: TopicRecord, raw, t_ns: int) -> None:
        """One message of ``rec`` received at ``t_ns`` (its log time): counted and queued for the writer."""
        with self.lock:
            if self.closed:                 # after close(): cannot be written any more
                self.dropped += 1
                return
            stamp = rec.take(raw)
            self.queue.put((rec.name, t_ns, raw, stamp))

    def add_lost(self, n: int) -> None:
        """Messages the RMW says were lost."""
        with self.lock:
            self.lost += int(n)

    # ---------------------------------------------------------------------------------------------- writing
    def write_loop(self) -> None:
        """Write each message; close the chunk (``sync``) when it is ``chunk_period_s`` old or ``chunk_bytes``
        big, also while no message comes. After a write failure, count what could not be written."""
        get = self.queue.get
        period, limit, fsync = self.chunk_period_s, self.chunk_bytes, self.fsync
        w = self.writer
        opened = None                      # monotonic time of the first message of the chunk being filled
        while True:
            timeout = None if opened is None else max(opened + period - time.monotonic(), 0.0)
            try:
                item = get(timeout=timeout)
            except queue.Empty:
                item = ()
            if item is None:
                break
            if self.failed_at is not None:
                if item:
                    with self.lock:
                        self.not_written += 1
                continue
            writing = bool(item)               # a message taken but not yet counted as written
            try:
                if item:
                    topic, t, raw, stamp = item
                    with self.wlock:
                        w.write_raw(topic, t, raw)
                    writing = False
                    now = time.time_ns()
                    with self.lock:
                        self.messages_written += 1
                        self.bytes_written += len(raw)
                        if stamp:
                            self.write_ages_ns.append(now - stamp)
                    if opened is None:
                        opened = time.monotonic()
                if opened is not None and (time.monotonic() - opened >= period or w.pending_chunk_bytes >= limit):
                    with self.wlock:
                        w.sync(fsync)
                    opened = None
            except Exception as exc:  # noqa: BLE001 - a full disk must not kill the callbacks: stop and say so
                self.fail(exc, w.mcap_path, int(writing))
        if self.failed_at is None and opened is not None:
            try:
                with self.wlock:
                    w.sync(fsync)
            except Exception as exc:  # noqa: BLE001
                self.fail(exc, w.mcap_path)

    def fail(self, exc: Exception, where: Path, taken: int = 0) -> None:
        """A write failed (ENOSPC, EIO, ...): the messages of the unfinished chunk are lost, nothing more is
        written; the bag is cut back to its last complete chunk and ``exit_status`` is set."""
        with self.lock:
            if self.failed_at is not None:
                return
            written = self.writer.unsynced_messages if self.writer._open else 0   # noqa: SLF001
            lost = written + taken
            self.lost_in_chunk = lost
            self.not_written += lost
            self.messages_written -= written
            self.bytes_written -= self.writer.unsynced_bytes
            self.error = f"{where}: write failed: {oserror_text(exc)}"
            self.exit_status = EXIT_WRITE_FAILED
            self.failed_at = time.monotonic()
        with self.wlock:
            self.writer.abandon(oserror_text(exc))
        self.log.error(f"{self.error}: recording stopped; the bag is cut back to its last complete chunk "
                       f"({self.writer.synced_bytes} bytes); {lost} messages of the unfinished chunk lost")

    def close(self) -> dict:
        """Write everything taken so far and close the bag (metadata.yaml); what arrives after is ``dropped``.
        Call once the subscriptions are gone. Idempotent; returns the per-topic message counts."""
        if self.finalised.is_set():
            return self.counts()
        with self.lock:
            self.closed = True
            self.queue.put(None)
        if self._thread.ident is not None:
            self._thread.join()
        else:
            self.write_loop()               # never started: write what is queued here
        with self.wlock:
            if self.failed_at is None:
                try:
                    self.writer.close(fsync=self.fsync)
                except Exception as exc:  # noqa: BLE001 - the summary did not fit: the chunks are still readable
                    self.error = f"{self.writer.mcap_path}: closing the bag failed: {oserror_text(exc)}"
                    self.exit_status = EXIT_WRITE_FAILED
                    self.writer.abandon(oserror_text(exc))
        with self.lock:
            self.not_written += self.dropped
            self.dropped = 0
        self.state = "failed" if self.exit_status else "stopped"
        self.finalised.set()
        counts = self.counts()
        msg = (f"{self.bag}: {self.messages_written} messages, {self.bytes_written} bytes "
               f"({', '.join(f'{t} {n}' for t, n in counts.items()) or 'no topics'}), "
               f"not written {self.not_written}"
               + (f" ({self.lost_in_chunk} in the chunk that failed, {self.not_written - self.lost_in_chunk} "
                  "received after)" if self.failed_at is not None else ""))
        if self.error or self.not_written:
            self.log.error(msg + f"; {self.error}")
        else:
            self.log.info("bag closed: " + msg)
        return counts

    def counts(self) -> dict:
        with self.lock:
            return {t: r.count for t, r in self.topics.items()}

    # ------------------------------------------------------------------------------------------ diagnostics
    def diagnostics(self) -> tuple[str, str, dict]:
        """``(level, message, values)`` of the recorder's status (see the module docstring)."""
        with self.lock:
            values = {f"count:{t}": r.count for t, r in self.topics.items()}
            values.update({f"gaps:{t}": r.gaps for t, r in self.topics.items() if r.msgtype == SAMPLE_BLOCK_TYPE})
            values.update({f"malformed:{t}": r.malformed for t, r in self.topics.items() if r.malformed})
            values.update({f"refused:{t}": why for t, why in self.refused.items()})
            values.update(queue_depth=self.queue.qsize(),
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
        return level, message, values
