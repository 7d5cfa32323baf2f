"""Reading and writing the contract's bags (``CONTRACT.md``, "Topics of a recorded experiment") with rosbags.

No ROS graph is needed: bags are rosbag2 directories (``metadata.yaml`` + one ``.mcap``) written by
``rosbags.rosbag2.Writer(version=9, storage_plugin=MCAP)``; the reader takes such a directory or the path of its
``.mcap`` file, whoever recorded it (``ros2 bag record``, rosbags, :class:`BagWriter`). One concern per module:

- :mod:`.codec`: the SampleBlock's CDR bytes with numpy (:func:`encode_sample_block`, :func:`decode_sample_block`).
- :mod:`.typestore`: the rosbags typestore of the Jazzy types and ``hexapod_msgs`` (:func:`typestore`).
- :mod:`.writer`: :class:`BagWriter` (buffered, log-time order, crash-safe chunks) and :class:`RawBagWriter`.
- :mod:`.scan`: opening a bag, also one cut short (:func:`open_reader`, :func:`scan_mcap`, :func:`recover_bag`).
- :mod:`.streams`: :class:`Stream`, :class:`ImuStream`, :class:`TriggerEdge` and a stream's timing checks.
- :mod:`.recording`: :func:`read_bag` -> :class:`Recording` (``builder``: one topic's blocks into a Stream).
- :mod:`.segments`: :func:`segment_experiments` -> :class:`ExperimentRecord` s, the streams sliced TRIGGER to END.

Errors are :class:`BagError` (a ``ValueError``) naming the bag and what is wrong; problems the data survive
(gaps, a timing disagreement, an aborted experiment) are warnings in ``Recording.warnings``.
"""
from __future__ import annotations

from hexapod_ros.contract import (  # noqa: F401  (re-exported for now: the bag API's contract names)
    ABORT, ACTUATOR_TRAJECTORY_TYPE, CONTRACT_TOPICS, END, EVENT_TOPIC, EVENT_TYPE, IMU_FRAME, IMU_TOPIC, IMU_TYPE,
    KIND_NAMES, MEASURED_POSE_TOPIC, REQUIRED_DESIGN_KEYS, SAMPLE_BLOCK_TYPE, SATURATION_TOPIC, SETPOINT_CHANNELS,
    SETPOINT_FRAME, SETPOINT_TOPIC, SETPOINT_UNITS, SETUP_TOPIC, START, STRING_TYPE, TRIGGER, TRIGGER_EDGE_TOPIC,
    TRIGGER_EDGE_TYPE, WRENCH_CHANNELS, WRENCH_FRAME, WRENCH_TOPIC, WRENCH_UNITS)
from hexapod_ros.io.bags import codec as _codec
from hexapod_ros.io.bags.codec import decode_sample_block, encode_sample_block, sample_block_info
from hexapod_ros.io.bags.errors import BagError
from hexapod_ros.io.bags.recording import Recording, read_bag
from hexapod_ros.io.bags.scan import McapScan, ScannedReader, open_reader, recover_bag, scan_mcap
from hexapod_ros.io.bags.segments import ExperimentRecord, ImuSlice, StreamSlice, segment_experiments
from hexapod_ros.io.bags.streams import IMU_IRREGULAR_SHARE, MAX_WARNINGS_PER_KIND, ImuStream, Stream, TriggerEdge
from hexapod_ros.io.bags.typestore import msg_dir, typestore
from hexapod_ros.io.bags.writer import BagWriter, RawBagWriter

#: nanoseconds a second (``bench/bench_bags.py`` reads ``bags._NS``)
_NS = _codec._NS

__all__ = [
    "BagError", "BagWriter", "RawBagWriter", "Recording", "Stream", "StreamSlice", "ExperimentRecord", "read_bag",
    "segment_experiments", "typestore", "msg_dir", "encode_sample_block", "decode_sample_block", "sample_block_info",
    "McapScan", "ScannedReader", "scan_mcap", "open_reader", "recover_bag", "TriggerEdge", "ImuStream", "ImuSlice",
    "IMU_IRREGULAR_SHARE", "MAX_WARNINGS_PER_KIND",
    # contract names, re-exported for now (import them from hexapod_ros.contract)
    "SETUP_TOPIC", "EVENT_TOPIC", "SETPOINT_TOPIC", "WRENCH_TOPIC", "CONTRACT_TOPICS",
    "SETPOINT_CHANNELS", "SETPOINT_UNITS", "SETPOINT_FRAME", "WRENCH_CHANNELS", "WRENCH_UNITS", "WRENCH_FRAME",
    "START", "TRIGGER", "END", "ABORT", "KIND_NAMES", "STRING_TYPE", "EVENT_TYPE", "SAMPLE_BLOCK_TYPE",
    "ACTUATOR_TRAJECTORY_TYPE", "REQUIRED_DESIGN_KEYS", "SATURATION_TOPIC", "TRIGGER_EDGE_TOPIC",
    "MEASURED_POSE_TOPIC", "IMU_TOPIC", "IMU_FRAME", "TRIGGER_EDGE_TYPE", "IMU_TYPE",
]
