"""Reading and writing the contract's bags (``CONTRACT.md``, "Topics of a recorded experiment") with rosbags.

No ROS graph is needed: bags are rosbag2 directories (``metadata.yaml`` + one ``.mcap``) written by
``rosbags.rosbag2.Writer(version=9, storage_plugin=MCAP)``; the reader takes such a directory or the path of its
``.mcap`` file, whoever recorded it (``ros2 bag record``, rosbags, :class:`BagWriter`). The project names bag
directories without a suffix (``out/siso_dry``), as ``ros2 bag record`` does: rosbags' ``AnyReader`` takes any path
ending in ``.bag`` for a ROS 1 bag file ("Is a directory"). A directory named ``*.bag`` (the project's names before
Part J) still reads everywhere: :func:`open_reader` opens its ``.mcap`` file instead. One concern per module:

- :mod:`.codec`: the SampleBlock's CDR bytes with numpy (:func:`encode_sample_block`, :func:`decode_sample_block`).
- :mod:`.typestore`: the rosbags typestore of the Jazzy types and ``hexapod_msgs`` (:func:`typestore`).
- :mod:`.writer`: :class:`BagWriter` (buffered, log-time order, crash-safe chunks) and :class:`RawBagWriter`.
- :mod:`.qos`: the offered QoS profiles a bag stores per topic (:func:`contract_qos`: the contract's).
- :mod:`.scan`: opening a bag, also one cut short (:func:`open_reader`, :func:`scan_mcap`, :func:`recover_bag`).
- :mod:`.streams`: :class:`Stream`, :class:`ImuStream`, :class:`TriggerEdge` and a stream's timing checks.
- :mod:`.recording`: :func:`read_bag` -> :class:`Recording` (``builder``: one topic's blocks into a Stream).
- :mod:`.segments`: :func:`segment_experiments` -> :class:`ExperimentRecord` s, the streams sliced TRIGGER to END.

Errors are :class:`BagError` (a ``ValueError``) naming the bag and what is wrong; problems the data survive
(gaps, a timing disagreement, an aborted experiment) are warnings in ``Recording.warnings``. The contract's names
(topics, types, channels) are in :mod:`hexapod_ros.contract`.
"""
from __future__ import annotations

from hexapod_ros.io.bags import codec as _codec
from hexapod_ros.io.bags.codec import decode_sample_block, encode_sample_block, sample_block_info
from hexapod_ros.io.bags.errors import BagError
from hexapod_ros.io.bags.qos import INFINITE, contract_qos, contract_qos_profiles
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
    "IMU_IRREGULAR_SHARE", "MAX_WARNINGS_PER_KIND", "INFINITE", "contract_qos", "contract_qos_profiles",
]
