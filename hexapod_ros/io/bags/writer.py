"""Writing the contract's bags: :class:`BagWriter` (rosbag2 directory, MCAP storage) and :class:`RawBagWriter`.

:class:`BagWriter` registers ``hexapod_msgs`` from the ``.msg`` texts of ``msg_defs/msg`` (or the installed
``share/hexapod_msgs/msg``) plus ``std_msgs/msg/String`` of the Jazzy typestore. Messages are buffered and written in
log-time order across topics when :meth:`BagWriter.flush` is called (and on close), as a recorder would interleave
them. The log time of a SampleBlock is the stamp of its last sample (when the block is complete), of an event or the
set-up its stamp. Readers do not rely on that order: rosbags' and mcap's indexed MCAP readers return messages sorted
by log time anyway, and :func:`hexapod_ros.io.bags.read_bag` sorts blocks by ``first_index``.

Every topic is registered with its offered QoS profiles (metadata.yaml ``offered_qos_profiles`` and the MCAP
channel's metadata, as rosbag2 stores them): the publishers' for :meth:`RawBagWriter.add_topic` when given, else what
the project's publishers offer (:func:`hexapod_ros.io.bags.qos.contract_qos`), so that a replay (``ros2 bag play``,
``hexapod-replay``) latches ``/hexapod/setup`` again.
"""
from __future__ import annotations

import io
import json
import math
import os
import sys
from pathlib import Path

import numpy as np
from rosbags.interfaces import ConnectionExtRosbag2
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.typesys import get_types_from_msg
from ruamel.yaml import YAML

from hexapod_ros.contract import (EVENT_TOPIC, EVENT_TYPE, IMU_FRAME, IMU_TOPIC, IMU_TYPE, KIND_NAMES,
                                  SAMPLE_BLOCK_TYPE, SETUP_TOPIC, STRING_TYPE, TRIGGER_EDGE_TOPIC, TRIGGER_EDGE_TYPE)
from hexapod_ros.io.bags.codec import _NS, encode_sample_block
from hexapod_ros.io.bags.errors import BagError
from hexapod_ros.io.bags.qos import contract_qos_profiles
from hexapod_ros.io.bags.typestore import typestore

__all__ = ["BagWriter", "RawBagWriter"]


class BagWriter:
    """Write a bag of the contract (a rosbag2 directory, MCAP storage). Use as a context manager::

        with BagWriter(path) as w:
            w.write_setup(text, t0)
            w.write_event(t1, "exp00", START, json.dumps(design))
            w.write_event(t2, "exp00", TRIGGER)
            w.write_blocks(SETPOINT_TOPIC, t2, 1000.0, SETPOINT_CHANNELS, SETPOINT_UNITS, SETPOINT_FRAME, poses)
            ...

    Messages are buffered and written sorted by log time on :meth:`flush` (and on close); call ``flush()`` after
    each experiment to bound the memory. A buffer over ``max_buffer_bytes`` is flushed on its own; messages with
    an earlier log time than what was flushed are still read correctly (MCAP readers sort by log time).
    """

    def __init__(self, path, *, max_buffer_bytes: int = 256 << 20):
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path}: exists already, not overwriting")
        self.typestore = typestore()
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._connections: dict[str, object] = {}
        self._pending: list = []
        self._pending_bytes = 0
        self._seq = 0
        self.max_buffer_bytes = int(max_buffer_bytes)
        self._open = False
        self.custom_data: dict[str, str] = {}

    def set_custom_data(self, key: str, value: str) -> None:
        """A ``custom_data`` entry of metadata.yaml (kept at close, as rosbag2 keeps its own)."""
        self.custom_data[str(key)] = str(value)
        self._writer.set_custom_data(str(key), str(value))
        if self._open:
            self.write_metadata()

    # context manager
    def open(self) -> "BagWriter":
        self._writer.open()
        self._open = True
        storage = getattr(self._writer, "storage", None)
        if not all(hasattr(storage, a) for a in ("chunk", "close_chunk", "bio", "path")):
            raise BagError(f"{self.path}: this rosbags version's MCAP writer lacks chunk/close_chunk/bio "
                           "(rosbags==0.11.9 is pinned): cannot bound what a crash loses")
        self.mcap_path = Path(storage.path)
        self.synced_bytes = storage.bio.tell()   # the file's bytes known to be complete records
        self.unsynced_messages = 0               # messages given to the storage since the last sync()
        self.unsynced_bytes = 0
        self.write_metadata()
        return self

    def __enter__(self) -> "BagWriter":
        return self.open()

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self._open = False
            self._pending.clear()
            self._writer.abort()
        return False

    def close(self, fsync: bool = False) -> None:
        """Write what is buffered, the MCAP summary and footer, and metadata.yaml (rewritten whole)."""
        if self._open:
            self.flush()
            self._writer.close()
            self._open = False
            if fsync:
                fd = os.open(self.mcap_path, os.O_RDONLY)
                try:
                    os.fsync(fd)
                finally:
                    os.close(fd)

    # crash safety (the recorder): chunks closed on time, metadata.yaml from the start, a clean cut on failure
    @property
    def pending_chunk_bytes(self) -> int:
        """Bytes of the MCAP chunk being filled (in memory: what a crash now would lose)."""
        return self._writer.storage.chunk.bio.tell() if self._open else 0

    def _write_now(self, conn, log_time_ns: int, raw) -> None:
        self._writer.write(conn, int(log_time_ns), raw)
        self.unsynced_messages += 1
        self.unsynced_bytes += len(raw)

    def sync(self, fsync: bool = False) -> None:
        """Close the MCAP chunk being filled (when it holds messages) and hand the file's bytes to the OS
        (``fsync``: to the disk too). After it, a SIGKILL loses nothing written so far: the bag reads up to here
        without its summary (:func:`read_bag` rebuilds the index by scanning the chunks). An ``OSError`` (a full
        disk: ENOSPC) propagates; ``unsynced_messages`` then counts the messages it lost."""
        st = self._writer.storage
        if st.chunk.msgs:
            st.close_chunk()
        st.bio.flush()
        if fsync:
            os.fsync(st.bio.fileno())
        self.synced_bytes = st.bio.tell()
        self.unsynced_messages = self.unsynced_bytes = 0

    def abandon(self, reason: str) -> None:
        """After a write error: close the file without a summary, cut it back to its last complete chunk
        (``synced_bytes``, so that no half record remains) and mark metadata.yaml ``failed``. Never raises."""
        if not self._open:
            return
        self._open = False
        self._pending.clear()
        st, self._writer.storage = self._writer.storage, None
        try:
            st.bio.close()
        except OSError:
            pass                                  # the buffer could not be written: it is cut off below anyway
        try:
            os.truncate(self.mcap_path, self.synced_bytes)
        except OSError:
            pass
        try:
            self.write_metadata(state=f"failed: {reason}")
        except OSError:
            pass

    def write_metadata(self, state: str = "recording") -> None:
        """Write metadata.yaml (rosbag2 v9, the same keys as rosbags writes on close) for what is open now: the
        topics registered so far, no message counts (``custom_data: hexapod_ros_state``: ``recording``, or why
        it failed). Rewritten whole by :meth:`close`; a bag whose metadata.yaml still says ``recording`` was not
        closed. Written to a temporary file and renamed, so it is never half written."""
        w = self._writer
        info = {
            "version": w.version, "storage_identifier": "mcap", "relative_file_paths": [self.mcap_path.name],
            "duration": {"nanoseconds": 0}, "starting_time": {"nanoseconds_since_epoch": 0}, "message_count": 0,
            "topics_with_message_count": [
                {"topic_metadata": {"name": c.topic, "type": c.msgtype,
                                    "serialization_format": c.ext.serialization_format,
                                    "offered_qos_profiles": dump_qos_v9(c.ext.offered_qos_profiles),
                                    "type_description_hash": c.digest},
                 "message_count": 0}
                for c in w.connections if isinstance(c.ext, ConnectionExtRosbag2)],
            "compression_format": "", "compression_mode": "",
            "files": [{"path": self.mcap_path.name, "starting_time": {"nanoseconds_since_epoch": 0},
                       "duration": {"nanoseconds": 0}, "message_count": 0}],
            "custom_data": {**self.custom_data, "hexapod_ros_state": state}, "ros_distro": "rosbags"}
        yaml = YAML(typ="safe")
        yaml.default_flow_style = False
        text = io.StringIO()
        yaml.dump({"rosbag2_bagfile_information": info}, text)
        tmp = self.path / "metadata.yaml.tmp"
        tmp.write_text(text.getvalue(), "utf8")
        tmp.replace(self.path / "metadata.yaml")

    def _connection(self, topic: str, msgtype: str):
        conn = self._connections.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, msgtype, typestore=self.typestore,
                                               offered_qos_profiles=contract_qos_profiles(topic))
            self._connections[topic] = conn
        elif conn.msgtype != msgtype:
            raise BagError(f"{self.path}: topic {topic} carries {conn.msgtype}, cannot write a {msgtype} on it")
        return conn

    def _put(self, conn, log_time_ns: int, raw) -> None:
        if not self._open:
            raise BagError(f"{self.path}: the writer is not open (use it as a context manager)")
        self._pending.append((int(log_time_ns), self._seq, conn, raw))
        self._seq += 1
        self._pending_bytes += len(raw)
        if self._pending_bytes > self.max_buffer_bytes:
            self.flush()

    def flush(self) -> None:
        """Write the buffered messages, sorted by log time (ties in the order they were given)."""
        self._pending.sort(key=lambda m: (m[0], m[1]))
        w = self._writer
        for t, _, conn, raw in self._pending:
            w.write(conn, t, raw)
        self._pending.clear()
        self._pending_bytes = 0

    # messages
    def _header(self, stamp_ns: int, frame_id: str = ""):
        """A std_msgs/Header of the bag's typestore stamped ``stamp_ns``."""
        T = self.typestore.types
        sec, nsec = divmod(int(stamp_ns), _NS)
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                                        frame_id=str(frame_id))

    def write_setup(self, text: str, stamp_ns: int) -> None:
        """The set-up YAML on ``/hexapod/setup`` (std_msgs/String), logged at ``stamp_ns``."""
        ts = self.typestore
        msg = ts.types[STRING_TYPE](data=str(text))
        self._put(self._connection(SETUP_TOPIC, STRING_TYPE), stamp_ns, ts.serialize_cdr(msg, STRING_TYPE))

    def write_event(self, stamp_ns: int, experiment_id: str, kind: int, design_json="") -> None:
        """An ExperimentEvent on ``/hexapod/experiment``; ``design_json`` may be a dict (dumped as JSON)."""
        if kind not in KIND_NAMES:
            raise BagError(f"event kind {kind!r} is not START, TRIGGER, END or ABORT (0..3)")
        if not isinstance(design_json, str):
            design_json = json.dumps(design_json, allow_nan=False)
        ts = self.typestore
        T = ts.types
        header = self._header(stamp_ns)
        msg = T[EVENT_TYPE](header=header, experiment_id=str(experiment_id), kind=int(kind),
                            design_json=design_json)
        self._put(self._connection(EVENT_TOPIC, EVENT_TYPE), stamp_ns, ts.serialize_cdr(msg, EVENT_TYPE))

    def write_trigger_edge(self, stamp_ns: int, experiment_id: str, stream: str, sample_index: int,
                           fraction: float = 0.0) -> None:
        """A TriggerEdge on ``/hexapod/trigger_edge`` (CONTRACT.md, "Optional topics"): the edge of experiment
        ``experiment_id`` lies ``fraction`` samples before sample ``sample_index`` of ``stream``."""
        ts = self.typestore
        T = ts.types
        header = self._header(stamp_ns)
        msg = T[TRIGGER_EDGE_TYPE](header=header, experiment_id=str(experiment_id), stream=str(stream),
                                   sample_index=int(sample_index), fraction=float(fraction))
        self._put(self._connection(TRIGGER_EDGE_TOPIC, TRIGGER_EDGE_TYPE), stamp_ns,
                  ts.serialize_cdr(msg, TRIGGER_EDGE_TYPE))

    def write_imu(self, stamp_ns: int, linear_acceleration, angular_velocity, frame_id: str = IMU_FRAME) -> None:
        """One sensor_msgs/Imu sample on ``/imu/data``: specific force (m/s^2) and angular velocity (rad/s) in the
        ``imu`` frame, orientation unknown (``orientation_covariance[0] = -1``, REP-145)."""
        ts = self.typestore
        T = ts.types
        header = self._header(stamp_ns, frame_id)
        V = T["geometry_msgs/msg/Vector3"]
        a, w = (np.asarray(v, dtype=float).reshape(3) for v in (linear_acceleration, angular_velocity))
        oc = np.zeros(9)
        oc[0] = -1.0
        msg = T[IMU_TYPE](header=header, orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                          orientation_covariance=oc, angular_velocity=V(x=w[0], y=w[1], z=w[2]),
                          angular_velocity_covariance=np.zeros(9), linear_acceleration=V(x=a[0], y=a[1], z=a[2]),
                          linear_acceleration_covariance=np.zeros(9))
        self._put(self._connection(IMU_TOPIC, IMU_TYPE), stamp_ns, ts.serialize_cdr(msg, IMU_TYPE))

    def write_block(self, topic: str, stamp_ns: int, sample_rate: float, channels, units, frame_id: str,
                    first_index: int, data, log_time_ns: int | None = None) -> None:
        """One SampleBlock: ``data`` (n, len(channels)); its log time is the stamp of its last sample unless
        ``log_time_ns`` is given."""
        data = np.asarray(data, dtype=np.float64)
        if data.ndim != 2 or data.shape[1] != len(channels) or len(units) != len(channels):
            raise BagError(f"{topic}: a block is (n, {len(channels)}) for channels {list(channels)} with one unit "
                           f"each, got data {data.shape} and {len(units)} units")
        if not (sample_rate > 0 and math.isfinite(sample_rate)):
            raise BagError(f"{topic}: sample_rate must be positive, got {sample_rate!r}")
        raw = encode_sample_block(stamp_ns, frame_id, sample_rate, channels, units, first_index, data)
        if log_time_ns is None:
            log_time_ns = int(stamp_ns) + round(max(data.shape[0] - 1, 0) * _NS / sample_rate)
        self._put(self._connection(topic, SAMPLE_BLOCK_TYPE), log_time_ns, raw)

    def write_blocks(self, topic: str, stamp0_ns: int, sample_rate: float, channels, units, frame_id: str, data,
                     first_index0: int = 0, block_size: int = 100) -> int:
        """Split ``data`` (n, c) into SampleBlocks of ``block_size`` samples; sample 0 of ``data`` has index
        ``first_index0`` and is due at ``stamp0_ns``; block k is stamped ``stamp0 + (first_index - first_index0) /
        sample_rate`` (rounded to the ns). Returns the first_index after the last sample."""
        data = np.asarray(data, dtype=np.float64)
        if data.ndim != 2:
            raise BagError(f"{topic}: data must be (n, {len(channels)}), got shape {data.shape}")
        if block_size < 1:
            raise BagError(f"block_size must be at least 1, got {block_size}")
        n = data.shape[0]
        for a in range(0, n, block_size):
            stamp = int(stamp0_ns) + round(a * _NS / sample_rate)
            self.write_block(topic, stamp, sample_rate, channels, units, frame_id, first_index0 + a,
                             data[a:a + block_size])
        return first_index0 + n


def _find_msg_text(msgtype: str) -> str | None:
    """The ``.msg`` text of ``pkg/msg/Type`` from ``<prefix>/share/<pkg>/msg/<Type>.msg`` (prefixes of
    ``AMENT_PREFIX_PATH``, then the venv's), None when there is none."""
    pkg, kind, name = msgtype.split("/")
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p] + [sys.prefix]
    for pre in prefixes:
        f = Path(pre) / "share" / pkg / kind / f"{name}.msg"
        if f.is_file():
            return f.read_text()
    return None


class RawBagWriter(BagWriter):
    """A :class:`BagWriter` that also writes already serialized CDR messages of any topic and type (the
    recorder's: the wire bytes as the publisher sent them, never re-serialized)."""

    def add_topic(self, topic: str, msgtype: str, offered_qos=()) -> None:
        """Register ``topic`` of ``msgtype`` (from its .msg text when the typestore lacks it) with the publishers'
        ``offered_qos`` profiles (rosbags ``Qos``; none given: the contract's, :func:`.qos.contract_qos`)."""
        if topic in self._connections:
            if self._connections[topic].msgtype != msgtype:
                raise BagError(f"{self.path}: topic {topic} carries {self._connections[topic].msgtype}, cannot "
                               f"record a {msgtype} on it")
            return
        ts = self.typestore
        if msgtype not in ts.types:
            text = _find_msg_text(msgtype)
            if text is None:
                raise BagError(f"{self.path}: no message definition for {msgtype} (no share/.../{msgtype}.msg)")
            ts.register(get_types_from_msg(text, msgtype))
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=ts, offered_qos_profiles=contract_qos_profiles(topic, offered_qos))
        self.write_metadata()               # a bag cut short still names its topics

    def write_raw(self, topic: str, log_time_ns: int, raw) -> None:
        """Write the CDR bytes ``raw`` of a registered topic at ``log_time_ns``, straight through to the storage
        (no sorting buffer: a recorder's log times arrive in order; MCAP readers sort by log time anyway)."""
        if not self._open:
            raise BagError(f"{self.path}: the writer is not open")
        self._write_now(self._connections[topic], log_time_ns, raw)
