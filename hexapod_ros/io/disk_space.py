"""Will the bag fit? The expected size of a campaign's bag and the free-space check before it starts (ROS-free).

The size is counted, not guessed: each recorded SampleBlock stream costs, per message, its CDR encoding
(:func:`hexapod_ros.io.bags.encode_sample_block` of a block of its shape) plus the MCAP Message record's header
(opcode 1 + length 8 + channel id 2 + sequence 4 + log time 8 + publish time 8 = 31 bytes, MCAP specification,
"Message" record) plus a message index entry (16 bytes: log time and offset), over the campaign's wall time: every
experiment's duration from its design (ramps plus periods) plus ``overhead_s`` per experiment (the check, the tare,
the planner's start delay, the wait for the DAQ), since the streams run between experiments too. Chunk headers,
the summary and metadata.yaml are in ``margin`` (the recorder writes uncompressed chunks: no credit is taken for
compression).
"""
from __future__ import annotations

import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hexapod_ros.io.bags import encode_sample_block
from hexapod_ros.contract import (FEEDBACK_TOPIC, IMU_TOPIC, MEASURED_POSE_TOPIC, SATURATION_TOPIC, SETPOINT_CHANNELS,
                                  SETPOINT_TOPIC, WRENCH_CHANNELS, WRENCH_TOPIC)

__all__ = ["StreamRate", "DiskSpaceError", "design_duration_s", "expected_bag_bytes", "check_free_space",
           "MCAP_MESSAGE_OVERHEAD", "expected_streams", "FixedMessageRate", "WRENCH_RATE", "FEEDBACK_RATE"]

#: bytes per message outside its CDR payload: the Message record header (31) and its MessageIndex entry (16)
MCAP_MESSAGE_OVERHEAD = 31 + 16
#: the DAQ's rate and the bridge's feedback rate assumed for the check (the fake's and the nodes' defaults)
WRENCH_RATE, FEEDBACK_RATE = 2000.0, 50.0
#: the measured motion (the Galil data record every 2 servo samples of 976.5625 us, in blocks of about 20 ms) and
#: the IMU (200 Hz as hexapod-run starts it, one sensor_msgs/Imu a sample)
MEASURED_POSE_RATE, IMU_RATE = 512.0, 200.0
#: CDR bytes of one sensor_msgs/Imu with frame_id "imu" (rosbags' serialize_cdr of an empty one)
IMU_MESSAGE_BYTES = 316


class DiskSpaceError(OSError):
    """The bag would not fit: one line naming the directory, the space needed and the space free."""


@dataclass(frozen=True)
class StreamRate:
    """One recorded SampleBlock stream: ``rate`` samples/s, ``channels`` names (their units as long), blocks of
    ``block`` samples, ``frame_id``."""
    topic: str
    rate: float
    channels: tuple
    block: int = 100
    frame_id: str = "base"

    def bytes_per_second(self) -> float:
        n = max(1, int(self.block))
        raw = encode_sample_block(0, self.frame_id, self.rate, tuple(self.channels), tuple(self.channels), 0,
                                  np.zeros((n, len(self.channels))))
        return (len(raw) + MCAP_MESSAGE_OVERHEAD) * self.rate / n


@dataclass(frozen=True)
class FixedMessageRate:
    """A recorded stream of ``rate`` messages/s of ``message_bytes`` CDR bytes each (not a SampleBlock)."""
    topic: str
    rate: float
    message_bytes: int

    def bytes_per_second(self) -> float:
        return (self.message_bytes + MCAP_MESSAGE_OVERHEAD) * self.rate


def expected_streams(sample_rate: float, pose_topics=(), measured: bool = True) -> list:
    """The streams a campaign's bag records: setpoints at the design's ``sample_rate`` in blocks of 100, the wrench
    and its saturation flags at :data:`WRENCH_RATE`, the actuator feedback at :data:`FEEDBACK_RATE` one sample a
    message, the measured pose and the IMU when ``measured`` (they are recorded whenever published), and
    ``pose_topics`` (a camera tracker's poses) at 5 Hz."""
    streams = [StreamRate(SETPOINT_TOPIC, sample_rate, SETPOINT_CHANNELS, 100),
               StreamRate(WRENCH_TOPIC, WRENCH_RATE, WRENCH_CHANNELS, 100, "load_cell"),
               StreamRate(SATURATION_TOPIC, WRENCH_RATE, ("saturated",), 100, "load_cell"),
               StreamRate(FEEDBACK_TOPIC, FEEDBACK_RATE, tuple(f"a{i}" for i in range(1, 7)), 1)]
    if measured:
        streams += [StreamRate(MEASURED_POSE_TOPIC, MEASURED_POSE_RATE, SETPOINT_CHANNELS, 10),
                    FixedMessageRate(IMU_TOPIC, IMU_RATE, IMU_MESSAGE_BYTES)]
    return streams + [StreamRate(t, 5.0, SETPOINT_CHANNELS, 1) for t in pose_topics]


def design_duration_s(design_jsons) -> float:
    """Seconds of motion of the experiments whose contract design_json dicts are given (ramps plus periods);
    ValueError naming the experiment and key when one is missing or not a positive number."""
    total = 0.0
    for i, d in enumerate(design_jsons):
        try:
            fs = float(d["sample_rate"])
            t = float(d["ramp_in_s"]) + float(d["ramp_out_s"]) + int(d["periods"]) * int(d["period_samples"]) / fs
        except (KeyError, TypeError, ValueError, ZeroDivisionError) as exc:
            raise ValueError(f"experiment {i}: design_json: cannot tell its duration ({type(exc).__name__}: "
                             f"{exc})") from None
        if not math.isfinite(t) or t <= 0 or fs <= 0:
            raise ValueError(f"experiment {i}: design_json gives a duration of {t!r} s")
        total += t
    return total


def expected_bag_bytes(design_jsons, streams, *, overhead_s: float = 10.0, fixed_bytes: int = 1 << 20) -> int:
    """Expected size in bytes of the bag of a campaign: see the module docstring."""
    seconds = design_duration_s(design_jsons) + overhead_s * (len(list(design_jsons)) + 1)
    return int(math.ceil(seconds * sum(s.bytes_per_second() for s in streams))) + int(fixed_bytes)


def _free_bytes(directory: Path) -> int:
    return int(shutil.disk_usage(directory).free)


def check_free_space(bag, expected_bytes: int, *, margin: float = 1.5, reserve_bytes: int = 64 << 20,
                     free_bytes=_free_bytes) -> dict:
    """Refuse (:class:`DiskSpaceError`) unless the filesystem of ``bag``'s directory (its nearest existing parent)
    has ``margin`` x ``expected_bytes`` + ``reserve_bytes`` free. Returns ``{directory, free, needed, expected}``."""
    d = Path(bag).absolute().parent
    while not d.exists() and d != d.parent:
        d = d.parent
    free = int(free_bytes(d))
    needed = int(math.ceil(margin * expected_bytes)) + int(reserve_bytes)
    info = {"directory": str(d), "free": free, "needed": needed, "expected": int(expected_bytes)}
    if free < needed:
        raise DiskSpaceError(f"{d}: {_mb(free)} free, the bag needs about {_mb(expected_bytes)} "
                             f"({_mb(needed)} with the {margin:g}x margin and {_mb(reserve_bytes)} reserve): free "
                             "space or record elsewhere")
    if not os.access(d, os.W_OK):
        raise DiskSpaceError(f"{d}: not writable")
    return info


def _mb(n: int) -> str:
    return f"{n / 1e6:.1f} MB"
