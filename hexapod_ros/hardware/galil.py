"""The Galil DMC-40x0 motion controller: its public API in one import (the concepts live in their own modules).

- :mod:`.galil_axes`: actuators 1-6 as axes A-F (``AXES``, ``ALL``, :func:`axis_name`).
- :mod:`.galil_scale`: encoder counts <-> actuator lengths (:class:`CountScale`, :func:`home_lengths`).
- :mod:`.galil_timebase`: the true servo period, TM x 1000/1024 us, and the DT exponent of a segment
  (:func:`dt_exponent`).
- :mod:`.galil_client`: one TCP connection speaking the controller's Ethernet ASCII protocol (:class:`GalilClient`,
  the :class:`GalilError` family), hardened against unsolicited messages and lost links.
- :mod:`.galil_streamer`: the contour-mode trajectory streamer (:class:`ContourStreamer`, :class:`StreamReport`).
- :mod:`.galil_segments`: a trajectory onto the contour segment grid (:func:`resample`; :func:`decimate`, its exact
  case).
- :mod:`.galil_protection`: the program that protects the motion on the controller itself.
"""
from __future__ import annotations

from hexapod_ros.hardware.galil_axes import ALL, AXES, N_AXES, axis_name
from hexapod_ros.hardware.galil_client import (CONTOUR_BUFFER, SC_FOUND_EDGE, GalilClient, GalilConnectionError,
                                               GalilError, GalilLimitError, GalilPositionError)
from hexapod_ros.hardware.galil_scale import CountScale, home_lengths
from hexapod_ros.hardware.galil_segments import decimate, resample
from hexapod_ros.hardware.galil_streamer import (QUEUE_AHEAD_M, QUEUE_AHEAD_MAX_S, QUEUE_AHEAD_S, ContourStreamer,
                                                 StreamAborted, StreamReport, TrajectoryRejected)
from hexapod_ros.hardware.galil_timebase import dt_exponent

__all__ = ["AXES", "N_AXES", "ALL", "axis_name", "CONTOUR_BUFFER", "SC_FOUND_EDGE", "QUEUE_AHEAD_S", "QUEUE_AHEAD_M",
           "QUEUE_AHEAD_MAX_S", "GalilError", "GalilConnectionError", "GalilLimitError", "GalilPositionError",
           "StreamAborted", "TrajectoryRejected", "CountScale", "home_lengths", "GalilClient", "dt_exponent",
           "StreamReport", "ContourStreamer", "resample", "decimate"]
