"""Reading and writing the contract's bags (``CONTRACT.md``, "Topics of a recorded experiment") with rosbags.

No ROS graph is needed: bags are rosbag2 directories (``metadata.yaml`` + one ``.mcap``) written by
``rosbags.rosbag2.Writer(version=9, storage_plugin=MCAP)``; the reader takes such a directory or the path of its
``.mcap`` file, whoever recorded it (``ros2 bag record``, rosbags, this module's :class:`BagWriter`).

Writing
    :class:`BagWriter` registers ``hexapod_msgs`` from the ``.msg`` texts of ``msg_defs/msg`` (or the installed
    ``share/hexapod_msgs/msg``) plus ``std_msgs/msg/String`` of the Jazzy typestore. Messages are buffered and
    written in log-time order across topics when :meth:`BagWriter.flush` is called (and on close), as a recorder
    would interleave them. The log time of a SampleBlock is the stamp of its last sample (when the block is
    complete), of an event or the set-up its stamp. Readers do not rely on that order: rosbags' and mcap's indexed
    MCAP readers return messages sorted by log time anyway, and :func:`read_bag` sorts blocks by ``first_index``.

Reading
    :func:`read_bag` returns a :class:`Recording`: the set-up text, the experiment events and one :class:`Stream` per
    SampleBlock topic, its blocks concatenated in ``first_index`` order. Lost samples are never filled: they are
    listed in ``Stream.gaps`` and in ``Recording.warnings`` (time and size). The SampleBlocks are decoded with
    numpy straight from their CDR bytes (:func:`decode_sample_block`, checked against rosbags' deserializer in the
    tests) whenever the bag's SampleBlock definition is the contract's; otherwise rosbags deserializes them with the
    types of the bag's own message definitions.

Segmenting
    :func:`segment_experiments` splits a recording by its ExperimentEvents into :class:`ExperimentRecord` s, each
    with the two streams sliced from TRIGGER to END (times in seconds relative to TRIGGER, from the block stamps
    and the sample rate). Nothing is resampled or transformed.

Optional topics (contract v2, CONTRACT.md "Optional topics"; a bag without them reads exactly as before)
    ``/hexapod/trigger_edge`` (TriggerEdge) becomes ``Recording.trigger_edges`` (a fraction outside [0, 1) is a
    warning, the edge ignored); ``/hexapod/measured_pose`` a :class:`Stream` like the setpoint's (other channels,
    units or frame: a warning, ignored); ``/imu/data`` (sensor_msgs/Imu) ``Recording.imu``: messages in another
    frame than ``imu`` are refused, and the whole stream when its stamps are not at a regular rate (the reason in
    a warning). :func:`segment_experiments` gives each experiment its edges by stream, the measured-pose slice and
    the IMU slice. A stream with an edge for the experiment (the wrench, the measured pose) is sliced and timed by
    its sample index, t = (index - sample_index + fraction) / sample_rate (the edge lies ``fraction`` samples
    before ``sample_index``, at the experiment's TRIGGER); an edge more than one sample away from where the stamps
    put the TRIGGER is a warning naming the experiment and both indices.

Errors are :class:`BagError` (a ``ValueError``) naming the bag and what is wrong; problems the data survive
(gaps, a timing disagreement, an aborted experiment) are warnings in ``Recording.warnings``.
"""
from __future__ import annotations

import heapq
import io
import json
import math
import os
import struct
import sys
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

__all__ = [
    "BagError", "BagWriter", "Recording", "Stream", "StreamSlice", "ExperimentRecord", "read_bag",
    "segment_experiments", "typestore", "msg_dir", "encode_sample_block", "decode_sample_block",
    "SETUP_TOPIC", "EVENT_TOPIC", "SETPOINT_TOPIC", "WRENCH_TOPIC", "CONTRACT_TOPICS",
    "SETPOINT_CHANNELS", "SETPOINT_UNITS", "SETPOINT_FRAME", "WRENCH_CHANNELS", "WRENCH_UNITS", "WRENCH_FRAME",
    "START", "TRIGGER", "END", "ABORT", "KIND_NAMES", "STRING_TYPE", "EVENT_TYPE", "SAMPLE_BLOCK_TYPE",
    "ACTUATOR_TRAJECTORY_TYPE", "REQUIRED_DESIGN_KEYS", "McapScan", "ScannedReader", "scan_mcap", "open_reader",
    "recover_bag", "SATURATION_TOPIC", "TRIGGER_EDGE_TOPIC", "MEASURED_POSE_TOPIC", "IMU_TOPIC", "IMU_FRAME",
    "TRIGGER_EDGE_TYPE", "IMU_TYPE", "TriggerEdge", "ImuStream", "ImuSlice",
]

from hexapod_ros.contract import (  # noqa: F401  (re-exported: the bag API's names)
    ABORT, ACTUATOR_TRAJECTORY_TYPE, CONTRACT_TOPICS, END, EVENT_TOPIC, EVENT_TYPE, IMU_FRAME, IMU_TOPIC, IMU_TYPE,
    KIND_NAMES, MEASURED_POSE_TOPIC, REQUIRED_DESIGN_KEYS, SAMPLE_BLOCK_TYPE, SATURATION_TOPIC, SETPOINT_CHANNELS,
    SETPOINT_FRAME, SETPOINT_TOPIC, SETPOINT_UNITS, SETUP_TOPIC, START, STRING_TYPE, TRIGGER, TRIGGER_EDGE_TOPIC,
    TRIGGER_EDGE_TYPE, WRENCH_CHANNELS, WRENCH_FRAME, WRENCH_TOPIC, WRENCH_UNITS)

_TOPIC_TYPES = {SETUP_TOPIC: STRING_TYPE, EVENT_TOPIC: EVENT_TYPE, SETPOINT_TOPIC: SAMPLE_BLOCK_TYPE,
                WRENCH_TOPIC: SAMPLE_BLOCK_TYPE}

_NS = 1_000_000_000


class BagError(ValueError):
    """A bag that cannot be read or written as the contract says: the message names the bag and the fault."""


# ------------------------------------------------------------------------------------------------ types
def msg_dir() -> Path:
    """The directory of the ``hexapod_msgs`` .msg texts: ``msg_defs/msg`` beside the package (source tree), else
    ``<prefix>/share/hexapod_msgs/msg`` of the venv or an ``AMENT_PREFIX_PATH`` entry (installed)."""
    import os

    import hexapod_ros

    candidates = [Path(hexapod_ros.__file__).resolve().parent.parent / "msg_defs" / "msg",
                  Path(sys.prefix) / "share" / "hexapod_msgs" / "msg"]
    candidates += [Path(p) / "share" / "hexapod_msgs" / "msg"
                   for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for c in candidates:
        if (c / "SampleBlock.msg").is_file() and (c / "ExperimentEvent.msg").is_file():
            return c
    raise BagError("cannot find the hexapod_msgs message definitions (SampleBlock.msg, ExperimentEvent.msg); "
                   f"looked in {', '.join(str(c) for c in candidates)}")


@lru_cache(maxsize=1)
def _project_types() -> dict:
    from rosbags.typesys import get_types_from_msg

    d = msg_dir()
    types = {}
    for p in sorted(d.glob("*.msg")):
        types.update(get_types_from_msg(p.read_text(), f"hexapod_msgs/msg/{p.stem}"))
    return types


def typestore():
    """A rosbags typestore with the Jazzy types and the project's ``hexapod_msgs`` (a new one per call)."""
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(_project_types())
    return ts


# ------------------------------------------------------------------------------------------- CDR codec
def _align(off: int, n: int) -> int:
    return off + (-off) % n


def _cdr_string(buf: bytearray, s: str) -> None:
    """Append a CDR string (aligned uint32 length including the NUL, bytes, NUL); offsets are relative to the
    byte after the 4-byte encapsulation header, which ``buf`` starts with."""
    b = s.encode()
    buf += b"\0" * ((-(len(buf) - 4)) % 4)
    buf += struct.pack("<I", len(b) + 1) + b + b"\0"


@lru_cache(maxsize=64)
def _block_template(frame_id: str, sample_rate: float, channels: tuple, units: tuple):
    """Bytes of a SampleBlock from frame_id to first_index (exclusive), for stamps at bytes 4..12."""
    buf = bytearray(b"\x00\x01\x00\x00") + bytearray(8)     # CDR little endian, then sec, nanosec
    _cdr_string(buf, frame_id)
    buf += b"\0" * ((-(len(buf) - 4)) % 8)
    buf += struct.pack("<d", sample_rate)
    for seq in (channels, units):
        buf += b"\0" * ((-(len(buf) - 4)) % 4)
        buf += struct.pack("<I", len(seq))
        for s in seq:
            _cdr_string(buf, s)
    buf += b"\0" * ((-(len(buf) - 4)) % 8)                  # uint64 first_index
    # first_index (8) then the uint32 length: the float64s start 8-aligned only after 4 bytes of padding
    return bytes(buf[12:]), len(buf)


_STAMP = struct.Struct("<iI")
_FI_LEN = struct.Struct("<QI")


def encode_sample_block(stamp_ns: int, frame_id: str, sample_rate: float, channels, units, first_index: int,
                        data: np.ndarray) -> bytes:
    """CDR bytes of one SampleBlock (little endian), byte for byte what rosbags' ``serialize_cdr`` writes."""
    meta, end = _block_template(frame_id, float(sample_rate), tuple(channels), tuple(units))
    flat = np.ascontiguousarray(data, dtype="<f8").reshape(-1)
    sec, nsec = divmod(int(stamp_ns), _NS)
    if not -2**31 <= sec < 2**31:
        raise BagError(f"stamp {stamp_ns} ns is out of the range of builtin_interfaces/Time (int32 seconds)")
    # after first_index (8) and the length (4), the float64s are 8-aligned (no padding for an empty sequence)
    pad = b"\0" * ((-(end + 12 - 4)) % 8) if flat.size else b""
    return b"".join((b"\x00\x01\x00\x00", _STAMP.pack(sec, nsec), meta, _FI_LEN.pack(int(first_index), flat.size),
                     pad, flat.tobytes()))


class _CdrError(Exception):
    pass


def _parse_block(raw) -> tuple:
    """Parse a SampleBlock CDR message: (stamp_ns, frame_id, sample_rate, channels, units, first_index, n_values,
    data_offset, meta_end, endian) where ``raw[12:meta_end]`` are the bytes from frame_id to first_index."""
    if len(raw) < 4 or raw[0] != 0 or raw[1] not in (0, 1):
        raise _CdrError("not a plain CDR message (encapsulation header)")
    e = "<" if raw[1] == 1 else ">"
    size = len(raw)

    def need(off, n):
        if off + n > size:
            raise _CdrError(f"message ends at byte {size}, field needs bytes {off}..{off + n}")

    def string(off):
        off = 4 + _align(off - 4, 4)
        need(off, 4)
        (n,) = struct.unpack_from(e + "I", raw, off)
        need(off + 4, n)
        if n == 0 or raw[off + 3 + n] != 0:
            raise _CdrError("string without its terminating NUL")
        return bytes(raw[off + 4: off + 3 + n]).decode(), off + 4 + n

    need(4, 8)
    sec, nsec = struct.unpack_from(e + "iI", raw, 4)
    frame_id, off = string(12)
    off = 4 + _align(off - 4, 8)
    need(off, 8)
    (rate,) = struct.unpack_from(e + "d", raw, off)
    off += 8
    seqs = []
    for _ in range(2):
        off = 4 + _align(off - 4, 4)
        need(off, 4)
        (count,) = struct.unpack_from(e + "I", raw, off)
        off += 4
        if count > size:
            raise _CdrError("string sequence longer than the message")
        items = []
        for _ in range(count):
            s, off = string(off)
            items.append(s)
        seqs.append(tuple(items))
    meta_end = 4 + _align(off - 4, 8)
    need(meta_end, 12)
    fi, n = struct.unpack_from(e + "QI", raw, meta_end)
    doff = 4 + _align(meta_end + 12 - 4, 8)
    if n and doff + 8 * n > size:
        raise _CdrError(f"data of {n} float64 runs past the end of the message ({size} bytes)")
    return sec * _NS + nsec, frame_id, rate, seqs[0], seqs[1], fi, n, doff, meta_end, e


def decode_sample_block(raw) -> dict:
    """Decode one SampleBlock from its CDR bytes with numpy: a dict of the fields, ``stamp_ns`` for the header
    stamp and ``data`` as a float64 array (n, len(channels)) (a copy)."""
    try:
        stamp, frame_id, rate, ch, un, fi, n, doff, _, e = _parse_block(raw)
    except (_CdrError, struct.error, UnicodeDecodeError) as exc:
        raise BagError(f"malformed SampleBlock: {exc}") from None
    flat = np.frombuffer(raw, dtype=e + "f8", count=n, offset=doff).astype(np.float64) if n else np.empty(0)
    c = len(ch)
    if c == 0 or n % c:
        raise BagError(f"malformed SampleBlock: {n} values is not a whole number of rows of {c} channels")
    return {"stamp_ns": stamp, "frame_id": frame_id, "sample_rate": rate, "channels": ch, "units": un,
            "first_index": fi, "data": flat.reshape(-1, c)}


# ------------------------------------------------------------------------------------------------ writer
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
        from rosbags.rosbag2 import StoragePlugin, Writer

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
        from rosbags.interfaces import ConnectionExtRosbag2
        from rosbags.rosbag2.metadata import dump_qos_v9
        from ruamel.yaml import YAML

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
            "custom_data": {"hexapod_ros_state": state}, "ros_distro": "rosbags"}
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
            conn = self._writer.add_connection(topic, msgtype, typestore=self.typestore)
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


# ------------------------------------------------------------------------------------------------ reader
@dataclass
class Stream:
    """One SampleBlock topic, its blocks in ``first_index`` order.

    ``first_index``, ``block_stamps_ns``, ``block_lengths`` (b,) int64 per block; ``data`` (n, c) float64 and
    ``index`` (n,) int64 per sample; ``gaps`` ``(first_missing_index, n_missing)`` with ``gap_stamps_ns`` the
    time the first missing sample was due; ``pauses`` ``(first_index, seconds)`` where the stamps jump ahead of
    the sample count (the stream paused without losing samples: the contract lets the streams pause between
    experiments, so a pause is not a warning; the sample times use each block's own stamp)."""
    topic: str
    sample_rate: float
    channels: tuple
    units: tuple
    frame_id: str
    first_index: np.ndarray
    block_stamps_ns: np.ndarray
    block_lengths: np.ndarray
    data: np.ndarray
    index: np.ndarray
    gaps: list = field(default_factory=list)
    gap_stamps_ns: list = field(default_factory=list)
    pauses: list = field(default_factory=list)

    @property
    def n_samples(self) -> int:
        return int(self.index.size)

    def sample_stamps_ns(self) -> np.ndarray:
        """(n,) int64 time of each sample: its block's stamp plus its offset in the block / sample_rate."""
        return _sample_stamps(self, 0, self.block_lengths.size)

    def times(self, origin_ns: int = 0) -> np.ndarray:
        """(n,) float64 seconds of each sample relative to ``origin_ns``."""
        return _sample_times(self, origin_ns, 0, self.block_lengths.size)


def _block_starts(s: Stream) -> np.ndarray:
    starts = np.zeros(s.block_lengths.size + 1, dtype=np.int64)
    np.cumsum(s.block_lengths, out=starts[1:])
    return starts


def _sample_times(s: Stream, origin_ns: int, b0: int, b1: int) -> np.ndarray:
    lengths = s.block_lengths[b0:b1]
    rel = (s.block_stamps_ns[b0:b1] - np.int64(origin_ns)).astype(np.float64) * 1e-9
    within = s.index[_block_starts(s)[b0]:_block_starts(s)[b1]] - np.repeat(s.first_index[b0:b1], lengths)
    return np.repeat(rel, lengths) + within / s.sample_rate


def _sample_stamps(s: Stream, b0: int, b1: int) -> np.ndarray:
    lengths = s.block_lengths[b0:b1]
    starts = _block_starts(s)
    within = s.index[starts[b0]:starts[b1]] - np.repeat(s.first_index[b0:b1], lengths)
    return np.repeat(s.block_stamps_ns[b0:b1], lengths) + np.rint(within * (_NS / s.sample_rate)).astype(np.int64)


@dataclass(frozen=True)
class TriggerEdge:
    """One ``/hexapod/trigger_edge`` message: the edge of ``experiment_id`` lies in (t(sample_index - 1),
    t(sample_index)] of ``stream``, ``fraction`` samples before ``sample_index`` (0 when unknown);
    ``stamp_ns`` the edge's time on the bag's clock."""
    stamp_ns: int
    experiment_id: str
    stream: str
    sample_index: int
    fraction: float


@dataclass
class ImuStream:
    """The accepted ``/imu/data`` samples (frame ``imu``, regular stamps), in stamp order: ``stamps_ns`` (n,),
    ``linear_acceleration`` (n, 3) specific force m/s^2, ``angular_velocity`` (n, 3) rad/s, both in ``imu`` axes;
    ``sample_rate`` from the median stamp interval; ``gaps`` ``(after_sample, n_missing)``."""
    stamps_ns: np.ndarray
    linear_acceleration: np.ndarray
    angular_velocity: np.ndarray
    sample_rate: float
    gaps: list = field(default_factory=list)


@dataclass
class Recording:
    """What :func:`read_bag` found. ``events``: ``(stamp_ns, experiment_id, kind, design_json)`` in time order;
    ``trigger_edges``: the :class:`TriggerEdge` s of the bag (contract v2, empty for a v1 bag); ``imu``: the
    accepted ``/imu/data`` (:class:`ImuStream`) or None."""
    path: Path
    setup_text: str | None
    events: list
    streams: dict
    warnings: list = field(default_factory=list)
    topics: dict = field(default_factory=dict)     # every topic of the bag -> (msgtype, message count)
    trigger_edges: list = field(default_factory=list)
    imu: ImuStream | None = None


#: an IMU stream is refused when more than this share of its stamp intervals is off a whole number of median
#: intervals by more than a quarter of one (a driver that stamps on arrival, not at the sample time)
IMU_IRREGULAR_SHARE = 0.01


def _imu_stream(where: str, samples: list, warnings: list) -> ImuStream | None:
    """The accepted IMU samples ``(stamp_ns, frame_id, acc (3,), gyro (3,))``: messages in another frame than
    ``imu`` are refused, and the whole stream when its stamps are not at a regular rate (warnings say why)."""
    if not samples:
        return None
    wrong = [sm for sm in samples if sm[1] != IMU_FRAME]
    if wrong:
        frames = sorted({sm[1] for sm in wrong})
        warnings.append(f"{where}: {IMU_TOPIC}: {len(wrong)} of {len(samples)} messages refused: frame_id "
                        f"{frames}, the contract says {IMU_FRAME!r}")
    ok = sorted((sm for sm in samples if sm[1] == IMU_FRAME), key=lambda sm: sm[0])
    if len(ok) < 3:
        if ok:
            warnings.append(f"{where}: {IMU_TOPIC}: refused: only {len(ok)} message(s) in frame {IMU_FRAME!r}, no rate")
        return None
    st = np.array([sm[0] for sm in ok], dtype=np.int64)
    dt = np.diff(st).astype(np.float64)
    med = float(np.median(dt))
    if not med > 0:
        warnings.append(f"{where}: {IMU_TOPIC}: refused: its stamps do not advance (median interval {med:g} ns)")
        return None
    k = np.rint(dt / med)
    off = np.abs(dt - k * med) > 0.25 * med
    bad = off | (k < 1)
    if bad.mean() > IMU_IRREGULAR_SHARE:
        i = int(np.argmax(bad))
        warnings.append(f"{where}: {IMU_TOPIC}: refused: not at a regular rate ({int(bad.sum())} of {dt.size} "
                        f"stamp intervals off a whole number of the median {med * 1e-6:.4g} ms by more than a "
                        f"quarter, the first {dt[i] * 1e-6:.4g} ms after message {i}); its samples are not used")
        return None
    keep = np.concatenate(([True], ~bad))
    gaps = [(int(i), int(k[i] - 1)) for i in np.flatnonzero((k > 1) & ~bad)]
    if gaps:
        warnings.append(f"{where}: {IMU_TOPIC}: {len(gaps)} gap(s), {sum(g[1] for g in gaps)} samples lost")
    acc = np.array([sm[2] for sm in ok], dtype=np.float64)[keep]
    gyro = np.array([sm[3] for sm in ok], dtype=np.float64)[keep]
    return ImuStream(st[keep], acc, gyro, _NS / med, gaps)


def _fmt_t(ns: int, t0: int | None) -> str:
    return f"t={(ns - t0) * 1e-9:.6f} s" if t0 is not None else f"stamp {ns} ns"


class _StreamBuilder:
    """Collects the SampleBlocks of one topic into one preallocated (n, c) array.

    Fast path (the bag's SampleBlock is the contract's): raw messages are batched, messages of one length are
    stacked into a (k, length) byte array and the stamps, first_index and data are taken out of fixed columns with
    numpy; a message whose frame_id/sample_rate/channels/units bytes differ from the batch's first, or that is not
    little-endian, goes through the scalar CDR parser (which reports a change mid-stream). Otherwise rosbags
    deserializes each message with the bag's own definitions.

    A message that cannot be used (malformed CDR, a value count that is not whole rows, a frame, rate, channels or
    units that differ from the topic's first block) is skipped, never the whole bag: :meth:`build` warns naming
    the topic and the message, and its samples become a gap in first_index (lost samples, left out downstream)."""

    BATCH = 2048

    def __init__(self, where: str, topic: str, capacity_blocks: int, fast: bool, deserialize):
        self.where, self.topic = where, topic
        self.fast, self.deserialize = fast, deserialize
        self.capacity_blocks = max(int(capacity_blocks), 1)
        self.meta = None            # (frame_id, rate, channels, units)
        self.c = 0
        self.buf = None
        self.pos = 0
        self.count = 0              # messages seen
        self.raws: list = []
        self.parts: list = []       # (first_index, stamp_ns, n, at) arrays of decoded batches
        self.fi, self.stamp, self.n, self.at = [], [], [], []   # blocks decoded one by one
        self.skipped: list = []     # (message number, why) of the messages skipped

    def _error(self, msg: str) -> BagError:
        return BagError(f"{self.where}: {self.topic}: {msg}")

    def _set_meta(self, meta, k: int) -> bool:
        """Take the topic's frame, rate, channels and units from its first usable block; False (the message
        skipped) for a block that has none usable or that differs from them."""
        if self.meta is None:
            frame_id, rate, ch, un = meta
            why = ("no channels" if not ch else
                   f"{len(ch)} channels {list(ch)} but {len(un)} units {list(un)}" if len(un) != len(ch) else
                   f"sample_rate {rate!r} is not a positive number" if not (rate > 0 and math.isfinite(rate))
                   else "")
            if why:
                self.skipped.append((k, why))
                return False
            self.meta, self.c = meta, len(ch)
            return True
        if meta != self.meta:
            names = ("frame_id", "sample_rate", "channels", "units")
            what = "; ".join(f"{nm} {a!r} -> {b!r}" for nm, a, b in zip(names, self.meta, meta) if a != b)
            self.skipped.append((k, f"differs from the topic's first block: {what}"))
            return False
        return True

    def _room(self, n: int, per_block: int) -> int:
        """Position of n more rows in the buffer (allocated for the topic's message count times ``per_block``
        rows, grown when needed)."""
        if self.buf is None:
            self.buf = np.empty((max(self.capacity_blocks * per_block, n), self.c), dtype=np.float64)
        elif self.pos + n > self.buf.shape[0]:
            grown = np.empty((max(2 * self.buf.shape[0], self.pos + n), self.c), dtype=np.float64)
            grown[:self.pos] = self.buf[:self.pos]
            self.buf = grown
        at = self.pos
        self.pos += n
        return at

    def _store(self, stamp: int, fi: int, flat: np.ndarray, k: int) -> None:
        c = self.c
        n = flat.size // c
        if flat.size == 0:          # an empty block carries nothing
            return
        if flat.size != n * c:
            self.skipped.append((k, f"block at first_index {fi} holds {flat.size} values, not a whole number of "
                                    f"rows of {c} channels"))
            return
        if fi >= 2**62:
            self.skipped.append((k, f"first_index {fi} is beyond 2**62"))
            return
        at = self._room(n, n)
        self.buf[at:at + n] = flat.reshape(n, c)
        self.fi.append(fi)
        self.stamp.append(stamp)
        self.n.append(n)
        self.at.append(at)

    def add(self, raw) -> None:
        self.count += 1
        if self.fast:
            self.raws.append(raw)
            if len(self.raws) >= self.BATCH:
                self._flush()
            return
        k = self.count - 1
        try:
            m = self.deserialize(raw)
            h = m.header
            meta = (h.frame_id, float(m.sample_rate), tuple(m.channels), tuple(m.units))
            stamp, fi, flat = int(h.stamp.sec) * _NS + int(h.stamp.nanosec), int(m.first_index), m.data
        except Exception as exc:  # noqa: BLE001 - rosbags raises several kinds
            self.skipped.append((k, f"cannot be deserialized: {' '.join(str(exc).split())}"))
            return
        if self._set_meta(meta, k):
            self._store(stamp, fi, np.asarray(flat, dtype=np.float64), k)

    def _add_scalar(self, raw, k: int) -> None:
        try:
            stamp, frame_id, rate, ch, un, fi, nv, doff, _, e = _parse_block(raw)
        except (_CdrError, struct.error, UnicodeDecodeError) as exc:
            self.skipped.append((k, f"malformed: {exc}"))
            return
        if self._set_meta((frame_id, rate, ch, un), k) and nv:
            self._store(stamp, fi, np.frombuffer(raw, e + "f8", nv, doff), k)

    def _flush(self) -> None:
        raws, self.raws = self.raws, []
        if not raws:
            return
        k0 = self.count - len(raws)
        lengths = np.fromiter(map(len, raws), dtype=np.int64, count=len(raws))
        for L in np.unique(lengths):
            sel = np.flatnonzero(lengths == L)
            self._batch([raws[i] for i in sel] if sel.size < len(raws) else raws, int(L), k0 + sel)

    def _batch(self, rows: list, L: int, ks: np.ndarray) -> None:
        """Decode messages of one length L with numpy (see the class docstring)."""
        try:
            _, frame_id, rate, ch, un, _, nv, doff, meta_end, e = _parse_block(rows[0])
            usable = (self.meta is not None and (frame_id, rate, ch, un) == self.meta) or (
                self.meta is None and bool(ch) and len(un) == len(ch) and rate > 0 and math.isfinite(rate))
        except (_CdrError, struct.error, UnicodeDecodeError):
            usable = False
        if not usable:              # one by one: each skipped or kept on its own
            for raw, k in zip(rows, ks):
                self._add_scalar(raw, int(k))
            return
        self._set_meta((frame_id, rate, ch, un), int(ks[0]))
        c = self.c
        if e != "<" or nv == 0 or doff + 8 * nv != L or nv % c:
            for raw, k in zip(rows, ks):
                self._add_scalar(raw, int(k))
            return
        a = np.frombuffer(b"".join(rows), dtype=np.uint8).reshape(len(rows), L)
        ok = (a[:, 0] == 0) & (a[:, 1] == 1)
        ok &= (a[:, 12:meta_end] == a[0, 12:meta_end]).all(axis=1)
        ok &= np.ascontiguousarray(a[:, meta_end + 8:meta_end + 12]).view("<u4")[:, 0] == nv
        if not ok.all():
            for i in np.flatnonzero(~ok):
                self._add_scalar(rows[i], int(ks[i]))
            a, ks = a[ok], ks[ok]
        fi = np.ascontiguousarray(a[:, meta_end:meta_end + 8]).view("<u8")[:, 0]
        if (fi >= 2**62).any():
            for i in np.flatnonzero(fi >= 2**62):
                self.skipped.append((int(ks[i]), f"first_index {int(fi[i])} is beyond 2**62"))
            keep = fi < 2**62
            a, fi, ks = a[keep], fi[keep], ks[keep]
        m = a.shape[0]
        if m == 0:
            return
        sec = np.ascontiguousarray(a[:, 4:8]).view("<i4")[:, 0].astype(np.int64)
        nsec = np.ascontiguousarray(a[:, 8:12]).view("<u4")[:, 0].astype(np.int64)
        ns = nv // c
        at = self._room(m * ns, ns)
        self.buf[at:at + m * ns].reshape(m, nv)[...] = a[:, doff:L].view("<f8")
        self.parts.append((fi.astype(np.int64), sec * _NS + nsec, np.full(m, ns, dtype=np.int64),
                           at + ns * np.arange(m, dtype=np.int64)))

    def build(self, warnings: list, t0: int | None) -> Stream | None:
        self._flush()
        for k, why in self.skipped[:MAX_WARNINGS_PER_KIND]:
            warnings.append(f"{self.where}: {self.topic}: message {k} skipped ({why}): its samples are lost")
        if len(self.skipped) > MAX_WARNINGS_PER_KIND:
            warnings.append(f"{self.where}: {self.topic}: and {len(self.skipped) - MAX_WARNINGS_PER_KIND} more "
                            f"messages skipped (the last: message {self.skipped[-1][0]}, {self.skipped[-1][1]})")
        if self.meta is None:
            return None
        frame_id, rate, ch, un = self.meta
        parts = self.parts + [tuple(np.asarray(x, dtype=np.int64) for x in (self.fi, self.stamp, self.n, self.at))]
        fi, stamp, n, at = (np.concatenate([p[j] for p in parts]) for j in range(4))
        if fi.size == 0:
            return None
        buf = self.buf[:self.pos]
        order = np.argsort(fi, kind="stable")
        if not np.array_equal(order, np.arange(order.size)):
            fi, stamp, n, at = fi[order], stamp[order], n[order], at[order]
        # duplicates (a block written twice) are dropped with a warning; any other overlap is an error
        keep = np.ones(fi.size, dtype=bool)
        for k in np.flatnonzero(fi[1:] < (fi[:-1] + n[:-1])) + 1:
            j = k - 1
            while not keep[j]:
                j -= 1
            if fi[k] == fi[j] and n[k] == n[j] and stamp[k] == stamp[j] and np.array_equal(
                    buf[at[k]:at[k] + n[k]], buf[at[j]:at[j] + n[j]]):
                keep[k] = False
                warnings.append(f"{self.topic}: block at first_index {fi[k]} ({_fmt_t(stamp[k], t0)}) is recorded "
                                "twice; the copy is ignored")
                continue
            end_prev = fi[j] + n[j]
            raise self._error(f"blocks overlap: first_index {fi[j]}..{end_prev - 1} ({_fmt_t(stamp[j], t0)}) and "
                              f"{fi[k]}..{fi[k] + n[k] - 1} ({_fmt_t(stamp[k], t0)}) hold different samples")
        if not keep.all():
            fi, stamp, n, at = fi[keep], stamp[keep], n[keep], at[keep]
        if np.array_equal(at, np.concatenate(([0], np.cumsum(n)[:-1]))) and self.pos == int(n.sum()):
            data = buf if self.pos >= 0.9 * self.buf.shape[0] else buf.copy()   # in order: no copy
        else:
            data = np.concatenate([buf[a:a + m] for a, m in zip(at, n)])
        idx = np.repeat(fi - np.concatenate(([0], np.cumsum(n)[:-1])), n) + np.arange(int(n.sum()), dtype=np.int64)
        s = Stream(self.topic, rate, ch, un, frame_id, fi, stamp, n, data, idx)
        bad = ~np.isfinite(data).all(axis=1)
        if bad.any():
            k = int(np.argmax(bad))
            warnings.append(f"{self.where}: {self.topic}: {int(bad.sum())} samples hold NaN or infinite values "
                            f"(the first at index {int(idx[k])}): read as lost samples")
        _check_timing(s, warnings, t0)
        return s


#: Warnings of one kind (gaps, stamps going back) given one by one per stream; the rest are summed up in one line.
MAX_WARNINGS_PER_KIND = 5


def _check_timing(s: Stream, warnings: list, t0: int | None) -> None:
    """Gaps in first_index, stamps that disagree with first_index / sample_rate, pauses."""
    fi, st, n = s.first_index, s.block_stamps_ns, s.block_lengths
    if fi.size < 2:
        return
    period = _NS / s.sample_rate
    missing = fi[1:] - (fi[:-1] + n[:-1])                       # >= 0 (overlaps were rejected)
    dt = (st[1:] - st[:-1]).astype(np.float64)
    expect = (fi[1:] - fi[:-1]) * period
    off = dt - expect                                           # > 0: stamps ahead of the count
    gaps = np.flatnonzero(missing > 0)
    for k in gaps:
        first = int(fi[k] + n[k])
        due = int(st[k] + round(n[k] * period))
        s.gaps.append((first, int(missing[k])))
        s.gap_stamps_ns.append(due)
        if len(s.gaps) <= MAX_WARNINGS_PER_KIND:
            warnings.append(f"{s.topic}: gap of {int(missing[k])} samples ({missing[k] / s.sample_rate:.6g} s) "
                            f"from index {first} at {_fmt_t(due, t0)}: lost samples, not filled")
    if gaps.size > MAX_WARNINGS_PER_KIND:
        rest = gaps[MAX_WARNINGS_PER_KIND:]
        warnings.append(f"{s.topic}: and {rest.size} more gaps ({int(missing[rest].sum())} samples lost in all, "
                        f"the last from index {int(fi[rest[-1]] + n[rest[-1]])}): lost samples, not filled")
    # stamps going back against the count by more than a sample
    back = np.flatnonzero(off < -period)
    for k in back[:MAX_WARNINGS_PER_KIND]:
        warnings.append(f"{s.topic}: stamps disagree with first_index / sample_rate: block at first_index "
                        f"{fi[k + 1]} ({_fmt_t(st[k + 1], t0)}) is stamped {-off[k] * 1e-9:.6g} s "
                        f"({-off[k] / period:.3g} samples) earlier than the previous block and the count give")
    if back.size > MAX_WARNINGS_PER_KIND:
        warnings.append(f"{s.topic}: and {back.size - MAX_WARNINGS_PER_KIND} more blocks stamped earlier than the "
                        "previous block and the count give (a wrong sample_rate?)")
    for k in np.flatnonzero(off > period):
        s.pauses.append((int(fi[k + 1]), float(off[k] * 1e-9)))
    # slow drift within runs without gaps or pauses: stamps vs the run's first stamp + count / rate
    breaks = np.flatnonzero((missing > 0) | (off > period) | (off < -period)) + 1
    worst, where = 0.0, None
    for a, b in zip(np.concatenate(([0], breaks)), np.concatenate((breaks, [fi.size]))):
        if b - a < 2:
            continue
        dev = (st[a:b] - st[a]).astype(np.float64) - (fi[a:b] - fi[a]) * period
        k = int(np.argmax(np.abs(dev)))
        if abs(dev[k]) > worst:
            worst, where = abs(dev[k]), a + k
    if worst > period:
        warnings.append(f"{s.topic}: stamps disagree with first_index / sample_rate by up to {worst * 1e-9:.6g} s "
                        f"({worst / period:.3g} samples) at first_index {fi[where]} ({_fmt_t(st[where], t0)}): "
                        "the sample clock drifts from the stamps' clock")


def _resolve(path) -> tuple[Path, list]:
    p = Path(path)
    notes = []
    if not p.exists():
        raise BagError(f"{p}: no such bag (neither a bag directory nor an .mcap file)")
    if p.is_dir():
        if not (p / "metadata.yaml").is_file():
            mcaps = sorted(p.glob("*.mcap"))
            if len(mcaps) == 1:
                notes.append(f"{p}: no metadata.yaml (the recorder did not close the bag?); reading {mcaps[0].name}")
                return mcaps[0], notes
            raise BagError(f"{p}: not a rosbag2 bag: no metadata.yaml"
                           + (f" and {len(mcaps)} .mcap files" if mcaps else ""))
        if p.suffix == ".bag":
            # rosbags' AnyReader takes any path ending in .bag for a ROS 1 bag: open the storage file instead
            mcaps = sorted(p.glob("*.mcap"))
            if len(mcaps) != 1:
                raise BagError(f"{p}: a rosbag2 directory named *.bag needs exactly one .mcap file, found "
                               f"{len(mcaps)}")
            return mcaps[0], notes
        return p, notes
    if p.suffix not in (".mcap", ".db3"):
        raise BagError(f"{p}: not a bag: expected a bag directory (with metadata.yaml) or an .mcap file")
    return p, notes


# ------------------------------------------------------------------------------- bags cut short (no summary)
_MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class McapScan:
    """What a sequential read of an MCAP file found (:func:`scan_mcap`): the schemas and channels (mcap
    records, by id), the messages per channel id as ``(log_time_ns, bytes)`` in file order, the complete chunks,
    ``good_bytes`` (end of the last complete record), ``size`` (of the file), ``footer`` (True when the file
    ends with its footer) and ``stop`` (why the scan stopped early, '' at the footer)."""
    path: Path
    schemas: dict
    channels: dict
    messages: dict
    chunks: int
    good_bytes: int
    size: int
    footer: bool
    stop: str

    def describe(self) -> str:
        n = sum(len(m) for m in self.messages.values())
        lost = self.size - self.good_bytes
        return (f"{self.chunks} complete chunk(s), {n} messages in {self.good_bytes} of {self.size} bytes"
                + (f"; the last {lost} bytes are lost ({self.stop})" if lost else
                   f"; {self.stop}" if self.stop else ""))


def scan_mcap(path) -> McapScan:
    """Read an MCAP file from its start with mcap's non-seeking ``StreamReader`` (no summary, footer or index
    needed: MCAP spec, "Chunk"), keeping every record up to the first one that is cut short or corrupt (a
    recorder killed, a full disk). A chunk is kept whole or not at all (its records are read only when the whole
    chunk record is there; its CRC is checked when it has one)."""
    from mcap.exceptions import EndOfFile, McapError, RecordLengthLimitExceeded
    from mcap.records import Channel, Chunk, Footer, Message, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    p = Path(path)
    size = p.stat().st_size
    schemas, channels, messages = {}, {}, {}
    chunks, good, footer, stop = 0, 0, False, ""

    def take(rec):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            messages.setdefault(rec.channel_id, []).append((int(rec.log_time), rec.data))

    with p.open("rb") as f:
        if f.read(8) != _MCAP_MAGIC:
            raise BagError(f"{p}: not an MCAP file (its first 8 bytes are not the MCAP magic)")
        f.seek(0)
        reader = StreamReader(f, emit_chunks=True, record_size_limit=max(size, 1))
        good = 8
        try:
            for rec in reader.records:
                if isinstance(rec, Chunk):
                    if not rec.compression and len(rec.data) != rec.uncompressed_size:
                        raise ValueError(f"a chunk of {len(rec.data)} bytes says {rec.uncompressed_size}")
                    inner = breakup_chunk(rec, validate_crc=True)
                    for r in inner:
                        take(r)
                    chunks += 1
                else:
                    take(rec)
                good = f.tell()
                if isinstance(rec, Footer):
                    footer = True
                    good = size
                    break
        except (EndOfFile, struct.error, RecordLengthLimitExceeded):
            stop = "" if good >= size else "the file ends inside a record"
        except (McapError, ValueError, EOFError, OSError, RuntimeError) as exc:
            stop = f"{type(exc).__name__}{': ' + str(exc) if str(exc) else ''}"
        except Exception as exc:  # noqa: BLE001 - a decompressor's own error on a cut chunk
            stop = f"{type(exc).__name__}: {exc}"
        if not footer and not stop:
            stop = "no footer"
    if good >= size and not footer:
        stop = stop or "no footer"
    return McapScan(p, schemas, channels, messages, chunks, min(good, size), size, footer, stop)


class ScannedReader:
    """The part of rosbags' ``AnyReader`` that the project uses (``connections``, ``typestore``, ``messages``,
    ``paths``, ``close``), over an :class:`McapScan`: for a bag whose MCAP has no footer or summary. The
    typestore is built as ``AnyReader`` builds it, from the bag's own message definitions (the project's where a
    definition is missing)."""

    def __init__(self, scan: McapScan, default_typestore=None):
        from rosbags.interfaces import (Connection, ConnectionExtRosbag2, MessageDefinition,
                                        MessageDefinitionFormat)
        from rosbags.rosbag2.metadata import parse_qos
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self.scan = scan
        self.paths = [scan.path]
        base = default_typestore if default_typestore is not None else typestore()
        types = dict(base.fielddefs)
        parsed = {}
        for sc in scan.schemas.values():
            if sc.encoding == "ros2msg" and sc.data:
                try:
                    parsed.update(get_types_from_msg(sc.data.decode(), sc.name))
                except Exception:  # noqa: BLE001 - then the project's definition (or none) is used
                    pass
        types.update(parsed)
        self.typestore = get_typestore(Stores.EMPTY)
        self.typestore.register(types)
        fmt = {"ros2msg": MessageDefinitionFormat.MSG, "ros2idl": MessageDefinitionFormat.IDL}
        self.connections = []
        for cid, ch in sorted(scan.channels.items()):
            sc = scan.schemas.get(ch.schema_id)
            if sc is None:
                continue
            try:
                qos = parse_qos(ch.metadata.get("offered_qos_profiles", "")) \
                    if ch.metadata.get("offered_qos_profiles") else []
            except Exception:  # noqa: BLE001
                qos = []
            msgdef = MessageDefinition(fmt.get(sc.encoding, MessageDefinitionFormat.NONE),
                                       sc.data.decode(errors="replace"))
            self.connections.append(Connection(cid, ch.topic, sc.name, msgdef, "", len(scan.messages.get(cid, [])),
                                               ConnectionExtRosbag2(ch.message_encoding, qos), self))

    def messages(self, connections=(), start=None, stop=None):
        """``(connection, log_time_ns, raw)`` of the given connections (all when empty), sorted by log time."""
        conns = list(connections) or self.connections
        lo, hi = -(2**63) if start is None else start, 2**63 if stop is None else stop
        def stream(c):
            msgs = sorted(self.scan.messages.get(c.id, []), key=lambda m: m[0])
            return ((t, c.id, k, raw, c) for k, (t, raw) in enumerate(msgs))

        for t, _, _, raw, c in heapq.merge(*[stream(c) for c in conns], key=lambda m: (m[0], m[1], m[2])):
            if lo <= t < hi:
                yield c, t, raw

    def open(self):
        return self

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def _storage_file(p: Path) -> Path | None:
    """The .mcap file of a bag directory (metadata.yaml's first file, else the only .mcap) or ``p`` itself."""
    if p.is_file():
        return p
    try:
        from ruamel.yaml import YAML
        info = YAML(typ="safe").load((p / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        f = p / info["relative_file_paths"][0]
        if f.is_file():
            return f
    except Exception:  # noqa: BLE001 - no or unreadable metadata.yaml: look for the file
        pass
    mcaps = sorted(p.glob("*.mcap"))
    return mcaps[0] if len(mcaps) == 1 else None


def open_reader(path, default_typestore=None):
    """``(reader, warnings)`` of a bag (directory or .mcap): rosbags' ``AnyReader``, or, when its MCAP file has
    no footer or summary (a recording cut by SIGKILL or a full disk: rosbags says "File end magic is invalid"),
    a :class:`ScannedReader` of everything up to the last complete chunk, with a warning that says so. Anything
    else that cannot be opened is a :class:`BagError` naming the bag."""
    from rosbags.highlevel import AnyReader

    p, warnings = _resolve(path)
    ts = default_typestore if default_typestore is not None else typestore()
    try:
        reader = AnyReader([p], default_typestore=ts)
        reader.open()
        return reader, warnings
    except Exception as exc:  # noqa: BLE001 - rosbags, yaml and the storages raise many kinds
        error = " ".join(f"{type(exc).__name__}: {exc}".split())   # one line (a YAML error has several)
    f = _storage_file(p)
    if f is None or f.suffix != ".mcap":
        raise BagError(f"{p}: cannot open the bag: {error}")
    if p.is_dir():
        # the directory did not open (metadata.yaml garbage, not UTF-8, wrong structure): the MCAP file holds
        # the data and its own index; metadata.yaml only repeats it (as with no metadata.yaml, see _resolve)
        try:
            reader = AnyReader([f], default_typestore=ts)
            reader.open()
            warnings.append(f"{p / 'metadata.yaml'}: unreadable ({error}); reading {f.name} on its own")
            return reader, warnings
        except Exception as exc:  # noqa: BLE001 - then scan it as a cut recording
            error = " ".join(f"{type(exc).__name__}: {exc}".split())
    try:
        with f.open("rb") as fh:
            is_mcap = fh.read(8) == _MCAP_MAGIC
        scan = scan_mcap(f) if is_mcap else None
    except OSError as exc:
        raise BagError(f"{f}: cannot read: {exc.strerror or exc}") from None
    if scan is None or not scan.channels:
        raise BagError(f"{p}: cannot open the bag: {error}"
                       + (f" (scanned: {scan.describe()}, no channel)" if scan is not None else ""))
    # a footer found by the scan but refused by rosbags: the file is cut inside its end magic, or its summary is
    # corrupt; every chunk before it is whole, so the scan has all the data
    cut = ("its summary or end magic is damaged" if scan.footer else
           "the recording was cut short (recorder killed, full disk?)")
    warnings.append(f"{f}: the MCAP has no footer or summary rosbags can read ({error}): {cut}; index rebuilt by "
                    f"scanning: {scan.describe()}. `hexapod-bag recover {p}` rewrites it as a whole bag")
    return ScannedReader(scan, ts), warnings


def recover_bag(path, out) -> tuple[Path, McapScan]:
    """Rewrite a bag cut short (see :func:`open_reader`) as a whole new bag ``out`` (a rosbag2 directory with its
    summary, index and metadata.yaml): every message up to the last complete chunk, same topics, types, offered
    QoS and log times. ``out`` must not exist; the cut bag is left as it is."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    p, _ = _resolve(path)
    f = _storage_file(p)
    if f is None or f.suffix != ".mcap":
        raise BagError(f"{p}: no .mcap file to recover")
    out = Path(out)
    if out.exists():
        raise BagError(f"{out}: exists already, not overwriting")
    try:
        scan = scan_mcap(f)
    except OSError as exc:
        raise BagError(f"{f}: cannot read: {exc.strerror or exc}") from None
    if not scan.channels:
        raise BagError(f"{f}: nothing to recover ({scan.describe()}, no channel)")
    reader = ScannedReader(scan)
    w = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP)
    try:
        w.open()
    except Exception as exc:  # noqa: BLE001 - rosbags' WriterError or an OSError
        raise BagError(f"{out}: cannot create the bag: {exc}") from None
    try:
        conns = {}
        for c in reader.connections:
            conns[c.id] = w.add_connection(c.topic, c.msgtype, typestore=reader.typestore,
                                           serialization_format=c.ext.serialization_format,
                                           offered_qos_profiles=list(c.ext.offered_qos_profiles))
        for c, t, raw in reader.messages():
            w.write(conns[c.id], t, raw)
        w.close()
    except BaseException:
        w.abort()
        raise
    return out, scan


def read_bag(path, *, require=(EVENT_TOPIC, SETPOINT_TOPIC, WRENCH_TOPIC)) -> Recording:
    """Read a bag of the contract (directory or .mcap): see the module docstring and :class:`Recording`.

    Every SampleBlock topic becomes a :class:`Stream`. ``require``: the topics whose absence is an error (a
    missing ``/hexapod/setup`` is a warning: ``setup_text`` is None). A bag cut short (no MCAP footer or summary:
    a recorder killed or out of disk) is read up to its last complete chunk, with a warning (:func:`open_reader`)."""
    project = typestore()
    reader, warnings = open_reader(path, project)
    where = str(reader.paths[0])
    try:
        return _read(reader, where, project, warnings, require)
    finally:
        try:
            reader.close()
        except Exception:  # noqa: BLE001
            pass


def _fields(ts, msgtype: str):
    """The field list of a type, message types expanded (to compare a bag's definition with the contract's)."""
    out = []
    for name, desc in ts.fielddefs[msgtype][1]:
        out.append((name, repr(desc)))
    return out


def _read(reader, where: str, project, warnings: list, require) -> Recording:
    ts = reader.typestore
    by_topic: dict[str, list] = {}
    for c in reader.connections:
        by_topic.setdefault(c.topic, []).append(c)
    topics = {t: (cs[0].msgtype, sum(c.msgcount for c in cs)) for t, cs in by_topic.items()}
    for t, want in _TOPIC_TYPES.items():
        if t in topics and any(c.msgtype != want for c in by_topic[t]):
            raise BagError(f"{where}: topic {t} carries {sorted({c.msgtype for c in by_topic[t]})}, the contract "
                           f"says {want}")
    missing = [t for t in require if t not in topics]
    if missing:
        raise BagError(f"{where}: missing contract topic(s) {', '.join(missing)} (the bag has "
                       f"{', '.join(sorted(topics)) or 'no topics'})")
    if SETUP_TOPIC not in topics:
        warnings.append(f"{where}: no {SETUP_TOPIC} topic: no set-up in the bag")

    block_topics = [t for t, (mt, _) in topics.items() if mt == SAMPLE_BLOCK_TYPE]
    fast = False
    if block_topics:
        try:
            fast = _fields(ts, SAMPLE_BLOCK_TYPE) == _fields(project, SAMPLE_BLOCK_TYPE) and \
                _fields(ts, "std_msgs/msg/Header") == _fields(project, "std_msgs/msg/Header")
        except KeyError:
            fast = False
        if not fast:
            warnings.append(f"{where}: the bag's SampleBlock definition differs from the contract's; decoding "
                            "with its own definition (slower)")
    builders = {t: _StreamBuilder(where, t, topics[t][1], fast,
                                  lambda raw: ts.deserialize_cdr(raw, SAMPLE_BLOCK_TYPE)) for t in block_topics}
    setups, events, edges, imu = [], [], [], []
    optional = []
    for t, want in ((TRIGGER_EDGE_TOPIC, TRIGGER_EDGE_TYPE), (IMU_TOPIC, IMU_TYPE)):
        if t in topics:
            if any(c.msgtype != want for c in by_topic[t]):
                warnings.append(f"{where}: topic {t} carries {sorted({c.msgtype for c in by_topic[t]})}, the "
                                f"contract says {want}: ignored")
            else:
                optional.append(t)
    wanted = [c for t in [SETUP_TOPIC, EVENT_TOPIC, *block_topics, *optional] for c in by_topic.get(t, [])]
    try:
        for conn, _, raw in reader.messages(connections=wanted):
            b = builders.get(conn.topic)
            if b is not None:
                b.add(raw)
            elif conn.topic == EVENT_TOPIC:
                m = ts.deserialize_cdr(raw, EVENT_TYPE)
                events.append((int(m.header.stamp.sec) * _NS + int(m.header.stamp.nanosec), str(m.experiment_id),
                               int(m.kind), str(m.design_json)))
            elif conn.topic == TRIGGER_EDGE_TOPIC:
                m = ts.deserialize_cdr(raw, TRIGGER_EDGE_TYPE)
                edges.append(TriggerEdge(int(m.header.stamp.sec) * _NS + int(m.header.stamp.nanosec),
                                         str(m.experiment_id), str(m.stream), int(m.sample_index),
                                         float(m.fraction)))
            elif conn.topic == IMU_TOPIC:
                m = ts.deserialize_cdr(raw, IMU_TYPE)
                la, av = m.linear_acceleration, m.angular_velocity
                imu.append((int(m.header.stamp.sec) * _NS + int(m.header.stamp.nanosec), str(m.header.frame_id),
                            (la.x, la.y, la.z), (av.x, av.y, av.z)))
            else:
                setups.append(ts.deserialize_cdr(raw, STRING_TYPE).data)
    except BagError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise BagError(f"{where}: cannot read the messages (truncated or corrupt bag?): "
                       f"{type(exc).__name__}: {exc}") from None
    if len(setups) > 1:
        same = all(s == setups[0] for s in setups)
        warnings.append(f"{where}: {SETUP_TOPIC} has {len(setups)} messages ({'identical' if same else 'different'})"
                        "; using the first")
    events.sort(key=lambda e: e[0])
    for e in events:
        if e[2] not in KIND_NAMES:
            warnings.append(f"{where}: event of experiment {e[1]!r} has unknown kind {e[2]} (ignored)")
    t0 = events[0][0] if events else None
    streams = {}
    for t, b in builders.items():
        s = b.build(warnings, t0)
        if s is None:
            if t in require:
                raise BagError(f"{where}: contract topic {t} has no messages")
            continue
        streams[t] = s
    for t, chans, units, frame in ((SETPOINT_TOPIC, SETPOINT_CHANNELS, SETPOINT_UNITS, SETPOINT_FRAME),
                                   (WRENCH_TOPIC, WRENCH_CHANNELS, WRENCH_UNITS, WRENCH_FRAME)):
        s = streams.get(t)
        if s is not None and (s.channels != chans or s.units != units or s.frame_id != frame):
            warnings.append(f"{where}: {t} has channels {list(s.channels)}, units {list(s.units)}, frame "
                            f"{s.frame_id!r}; the contract says {list(chans)}, {list(units)}, {frame!r}")
    mp = streams.get(MEASURED_POSE_TOPIC)
    if mp is not None and (mp.channels != SETPOINT_CHANNELS or mp.units != SETPOINT_UNITS
                           or mp.frame_id != SETPOINT_FRAME):
        warnings.append(f"{where}: {MEASURED_POSE_TOPIC} has channels {list(mp.channels)}, units {list(mp.units)}, "
                        f"frame {mp.frame_id!r}; the contract says those of {SETPOINT_TOPIC} "
                        f"({list(SETPOINT_CHANNELS)}, {list(SETPOINT_UNITS)}, {SETPOINT_FRAME!r}): ignored")
        del streams[MEASURED_POSE_TOPIC]
    good_edges = []
    for e in edges:
        if not (math.isfinite(e.fraction) and 0.0 <= e.fraction < 1.0):
            warnings.append(f"{where}: {TRIGGER_EDGE_TOPIC}: edge of experiment {e.experiment_id!r} on {e.stream} "
                            f"has fraction {e.fraction!r}, the contract says [0, 1): ignored")
        else:
            good_edges.append(e)
    return Recording(Path(where), setups[0] if setups else None, events, streams, warnings, topics,
                     sorted(good_edges, key=lambda e: e.stamp_ns), _imu_stream(where, imu, warnings))


# ---------------------------------------------------------------------------------------------- segments
@dataclass
class StreamSlice:
    """One stream within one experiment: ``t`` (m,) s relative to TRIGGER, ``data`` (m, c), ``index`` (m,),
    ``gaps`` ``(first_missing_index, n_missing)`` due inside the experiment, ``gap_t`` their times (s, rel.
    TRIGGER)."""
    topic: str
    sample_rate: float
    channels: tuple
    units: tuple
    frame_id: str
    t: np.ndarray
    data: np.ndarray
    index: np.ndarray
    gaps: list = field(default_factory=list)
    gap_t: list = field(default_factory=list)
    alignment: str = "stamps"   # how ``t`` was found: "stamps" or "trigger_edge:<stream>" (from the sample index)


@dataclass
class ImuSlice:
    """The IMU samples of one experiment: ``t`` (m,) s relative to TRIGGER (from their stamps), specific force
    ``linear_acceleration`` and ``angular_velocity`` (m, 3) in ``imu`` axes, ``sample_rate`` of the stream."""
    t: np.ndarray
    linear_acceleration: np.ndarray
    angular_velocity: np.ndarray
    sample_rate: float


@dataclass
class ExperimentRecord:
    """One finished experiment: the design, its event times (ns) and the two streams from TRIGGER to END."""
    experiment_id: str
    design: dict
    start_ns: int
    trigger_ns: int
    end_ns: int
    setpoint: StreamSlice
    wrench: StreamSlice
    sample_rate: float          # the design's (setpoint) sample rate
    ramp_in_s: float
    ramp_out_s: float
    periods: int                # P
    period_samples: int         # N
    period_s: float             # N / sample_rate
    excitation_start_ns: int    # trigger + ramp_in_s: sample 0 of period 0
    edges: dict = field(default_factory=dict)   # stream -> the TriggerEdge of this experiment (contract v2)
    measured: StreamSlice | None = None         # /hexapod/measured_pose from TRIGGER to END, if the bag has it
    imu: ImuSlice | None = None                 # /imu/data from TRIGGER to END, if the bag has it

    @property
    def excitation_start_s(self) -> float:
        """Start of period 0 in seconds relative to TRIGGER (= ramp_in_s)."""
        return self.ramp_in_s

    @property
    def streams(self) -> dict:
        return {self.setpoint.topic: self.setpoint, self.wrench.topic: self.wrench}


def _design(text: str, eid: str, where: str) -> dict:
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise BagError(f"{where}: experiment {eid!r}: design_json on START is not valid JSON: {exc}") from None
    if not isinstance(d, dict):
        raise BagError(f"{where}: experiment {eid!r}: design_json is not a JSON object")
    for k in REQUIRED_DESIGN_KEYS:
        if k not in d:
            raise BagError(f"{where}: experiment {eid!r}: design_json misses the required key {k!r}")

    def num(k, positive):
        v = d[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or \
                (v <= 0 if positive else v < 0):
            raise BagError(f"{where}: experiment {eid!r}: design_json key {k!r} must be a "
                           f"{'positive' if positive else 'non-negative'} number, got {v!r}")
        return v

    num("sample_rate", True)
    num("ramp_in_s", False)
    num("ramp_out_s", False)
    for k in ("period_samples", "periods"):
        if isinstance(d[k], bool) or not isinstance(d[k], int) or d[k] < 1:
            raise BagError(f"{where}: experiment {eid!r}: design_json key {k!r} must be a positive whole number, "
                           f"got {d[k]!r}")
    for k in ("excited_lines", "dofs"):
        if not isinstance(d[k], list):
            raise BagError(f"{where}: experiment {eid!r}: design_json key {k!r} must be a list, got {d[k]!r}")
    return d


def _slice(s: Stream, t0_ns: int, t1_ns: int, trigger_ns: int) -> StreamSlice:
    """The samples due in [t0 - half a sample, t1 + half a sample]."""
    half = 0.5 * _NS / s.sample_rate
    starts = _block_starts(s)
    last_stamp = s.block_stamps_ns + np.rint((s.block_lengths - 1) * (_NS / s.sample_rate)).astype(np.int64)
    b0 = int(np.searchsorted(last_stamp, t0_ns - half, side="left"))
    b1 = int(np.searchsorted(s.block_stamps_ns, t1_ns + half, side="right"))
    if b1 <= b0:
        e = np.empty(0)
        return StreamSlice(s.topic, s.sample_rate, s.channels, s.units, s.frame_id, e, s.data[:0],
                           s.index[:0], [], [])
    stamps = _sample_stamps(s, b0, b1)
    a = int(np.searchsorted(stamps, t0_ns - half, side="left"))
    b = int(np.searchsorted(stamps, t1_ns + half, side="right"))
    t = _sample_times(s, trigger_ns, b0, b1)[a:b]
    lo, hi = starts[b0] + a, starts[b0] + b
    gaps, gap_t = [], []
    for g, gs in zip(s.gaps, s.gap_stamps_ns):
        if t0_ns - half <= gs <= t1_ns + half:
            gaps.append(g)
            gap_t.append((gs - trigger_ns) * 1e-9)
    return StreamSlice(s.topic, s.sample_rate, s.channels, s.units, s.frame_id, t, s.data[lo:hi], s.index[lo:hi],
                       gaps, gap_t)


def _slice_by_edge(s: Stream, edge: TriggerEdge, duration_ns: int) -> StreamSlice:
    """The samples of ``s`` in [-half a sample, duration + half a sample] relative to the edge, their times from
    the sample index: t = (index - sample_index + fraction) / sample_rate (the edge is ``fraction`` samples before
    ``sample_index``, CONTRACT.md "Optional topics")."""
    fs = s.sample_rate
    t_all = (s.index - np.int64(edge.sample_index)).astype(np.float64) / fs + edge.fraction / fs
    lo = int(np.searchsorted(t_all, -0.5 / fs, side="left"))
    hi = int(np.searchsorted(t_all, duration_ns * 1e-9 + 0.5 / fs, side="right"))
    i_lo = edge.sample_index - 1
    i_hi = edge.sample_index + int(math.ceil(duration_ns * 1e-9 * fs)) + 1
    gaps, gap_t = [], []
    for g in s.gaps:
        if i_lo <= g[0] <= i_hi:
            gaps.append(g)
            gap_t.append((g[0] - edge.sample_index + edge.fraction) / fs)
    return StreamSlice(s.topic, fs, s.channels, s.units, s.frame_id, t_all[lo:hi], s.data[lo:hi], s.index[lo:hi],
                       gaps, gap_t, f"trigger_edge:{s.topic}")


def _index_at(s: Stream, when_ns: int) -> float | None:
    """The (fractional) sample index the stamps of ``s`` give for the time ``when_ns`` (nearest sample's stamp
    plus the offset times the rate), None for an empty stream."""
    if s.index.size == 0:
        return None
    st = s.sample_stamps_ns()
    k = int(np.clip(np.searchsorted(st, when_ns), 0, st.size - 1))
    if k > 0 and abs(st[k - 1] - when_ns) < abs(st[k] - when_ns):
        k -= 1
    return float(s.index[k]) + (when_ns - int(st[k])) * 1e-9 * s.sample_rate


def _aligned_slice(s: Stream, edge, trigger_ns: int, end_ns: int, eid: str, where: str, warn: list) -> StreamSlice:
    """By the experiment's trigger edge on this stream when there is one (checked against the stamps: more than
    one sample apart is a warning with both values), else by stamps."""
    if edge is None:
        return _slice(s, trigger_ns, end_ns, trigger_ns)
    by_stamps = _index_at(s, trigger_ns)
    by_edge = edge.sample_index - edge.fraction
    if by_stamps is not None and abs(by_edge - by_stamps) > 1.0:
        warn.append(f"{where}: experiment {eid!r}: {TRIGGER_EDGE_TOPIC} puts its TRIGGER at {s.topic} sample "
                    f"{by_edge:.3f} (index from the edge), its stamps at sample {by_stamps:.3f} (index from the "
                    f"stamps): {by_edge - by_stamps:+.3f} samples ({(by_edge - by_stamps) / s.sample_rate * 1e3:+.3f}"
                    " ms) apart; aligned by the edge")
    return _slice_by_edge(s, edge, end_ns - trigger_ns)


def _imu_slice(imu: ImuStream | None, trigger_ns: int, end_ns: int) -> ImuSlice | None:
    if imu is None:
        return None
    half = 0.5 * _NS / imu.sample_rate
    a = int(np.searchsorted(imu.stamps_ns, trigger_ns - half, side="left"))
    b = int(np.searchsorted(imu.stamps_ns, end_ns + half, side="right"))
    if b <= a:
        return None
    return ImuSlice((imu.stamps_ns[a:b] - np.int64(trigger_ns)).astype(np.float64) * 1e-9,
                    imu.linear_acceleration[a:b], imu.angular_velocity[a:b], imu.sample_rate)


def segment_experiments(recording: Recording, warnings: list | None = None) -> list[ExperimentRecord]:
    """The finished experiments of a recording, in TRIGGER order. Aborted, unfinished or out-of-order experiments
    are skipped with a warning (appended to ``warnings``, default ``recording.warnings``). A design_json that is
    not JSON or misses a required key is a :class:`BagError` naming the experiment and the key."""
    where = str(recording.path)
    warn = recording.warnings if warnings is None else warnings
    for t in (SETPOINT_TOPIC, WRENCH_TOPIC):
        if t not in recording.streams:
            raise BagError(f"{where}: missing contract topic {t}: cannot segment the experiments")
    sp, wr = recording.streams[SETPOINT_TOPIC], recording.streams[WRENCH_TOPIC]
    per_id: dict[str, list] = {}
    for ev in recording.events:
        if ev[2] in KIND_NAMES:
            per_id.setdefault(ev[1], []).append(ev)
    out = []
    for eid, evs in per_id.items():
        kinds = [e[2] for e in evs]
        names = " ".join(KIND_NAMES[k] for k in kinds)
        if ABORT in kinds:
            warn.append(f"{where}: experiment {eid!r} was aborted ({names}): skipped")
            continue
        if kinds != [START, TRIGGER, END]:
            if kinds[:2] == [START, TRIGGER] and END not in kinds:
                warn.append(f"{where}: experiment {eid!r} is unfinished (no END): skipped")
            else:
                warn.append(f"{where}: experiment {eid!r} has events {names}, expected START TRIGGER END: skipped")
            continue
        (start_ns, _, _, dj), (trigger_ns, *_), (end_ns, *_) = evs
        d = _design(dj, eid, where)
        rate = float(d["sample_rate"])
        ramp_in, ramp_out = float(d["ramp_in_s"]), float(d["ramp_out_s"])
        P, N = int(d["periods"]), int(d["period_samples"])
        if abs(rate - sp.sample_rate) > 1e-9 * rate:
            warn.append(f"{where}: experiment {eid!r}: design sample_rate {rate} Hz but {SETPOINT_TOPIC} is "
                        f"sampled at {sp.sample_rate} Hz")
        edges = {}
        for e in recording.trigger_edges:
            if e.experiment_id == eid:
                if e.stream in edges:
                    warn.append(f"{where}: experiment {eid!r}: more than one {TRIGGER_EDGE_TOPIC} edge on "
                                f"{e.stream}: using the first (sample {edges[e.stream].sample_index})")
                    continue
                edges[e.stream] = e
        for stream in edges:
            if stream not in (WRENCH_TOPIC, MEASURED_POSE_TOPIC):
                warn.append(f"{where}: experiment {eid!r}: a {TRIGGER_EDGE_TOPIC} edge on {stream!r}, which is "
                            f"not {WRENCH_TOPIC} or {MEASURED_POSE_TOPIC}: not used")
        ssp = _slice(sp, trigger_ns, end_ns, trigger_ns)
        swr = _aligned_slice(wr, edges.get(WRENCH_TOPIC), trigger_ns, end_ns, eid, where, warn)
        mp = recording.streams.get(MEASURED_POSE_TOPIC)
        smp = None if mp is None else _aligned_slice(mp, edges.get(MEASURED_POSE_TOPIC), trigger_ns, end_ns, eid,
                                                     where, warn)
        expected = round(ramp_in * rate) + P * N + round(ramp_out * rate)
        lost = sum(g[1] for g in ssp.gaps)
        if ssp.index.size + lost != expected:
            warn.append(f"{where}: experiment {eid!r}: {SETPOINT_TOPIC} has {ssp.index.size} samples"
                        f"{f' (+{lost} lost)' if lost else ''} between TRIGGER and END, the design plays "
                        f"{expected} (ramps {ramp_in} + {ramp_out} s, {P} x {N})")
        if swr.index.size == 0:
            warn.append(f"{where}: experiment {eid!r}: no {WRENCH_TOPIC} samples between TRIGGER and END")
        out.append(ExperimentRecord(eid, d, start_ns, trigger_ns, end_ns, ssp, swr, rate, ramp_in, ramp_out, P, N,
                                    N / rate, trigger_ns + round(ramp_in * _NS), edges,
                                    smp if smp is not None and smp.index.size else None,
                                    _imu_slice(recording.imu, trigger_ns, end_ns)))
    out.sort(key=lambda r: r.trigger_ns)
    return out
