"""The fake rig's one hardware clock, shared by every fake device process on the host.

A real rig has one oscillator per device; the fake rig has one for all of them: the host's ``CLOCK_MONOTONIC``
(``time.monotonic_ns``), the same in every process of one machine. Each fake counts its own samples on it: the
fake controller's servo sample ``n`` is at ``epoch + n * servo period``, the fake DAQ's sample ``j`` at
``start + j / sample_rate``. What a fake records is computed from these counts, never from when a thread ran.

Fake-only topics (never on hardware; their names are in :mod:`hexapod_ros.contract`):

- ``/fake/actuator_truth`` (SampleBlock ``a1 .. a6``, m, frame ``base``): the simulated true actuator lengths;
  ``first_index`` is the controller's servo sample of the first row, ``sample_rate`` 1 / servo period, and
  ``header.stamp`` the ``CLOCK_MONOTONIC`` time of that sample (not the ROS clock). A jump in ``first_index`` is
  lost truth.
- ``/fake/trigger_line`` (hexapod_msgs/TriggerEdge): each rising edge of the controller's trigger output, located
  in the controller's servo clock: ``stream`` ``/fake/galil_servo``, ``sample_index`` the servo sample at which the
  output rose, ``header.stamp`` its ``CLOCK_MONOTONIC`` time, ``experiment_id`` empty (the wire does not know).
"""
from __future__ import annotations

import time

__all__ = ["now_ns"]


def now_ns() -> int:
    """The fake rig's clock: CLOCK_MONOTONIC, ns."""
    return time.monotonic_ns()

