"""What the robot_state node shows, without ROS: the rig's joint positions and the platform's measured and commanded
poses in ``base``, at a plotting rate.

:class:`RigView` takes the actuator feedback (lengths, SampleBlock rows) and the setpoint stream (datum poses) block
by block and gives at most one view per ``1 / rate_hz`` of each stream's own sample clock (the last sample of a
block that reaches the next slot), so the rate never depends on when a callback ran. The measured pose comes from
the lengths by forward kinematics (eq. 6 inverted, started from the last pose); the commanded one from the datum
pose through the set-up's home and datum (eq. 9's commanded side).
"""
from __future__ import annotations

import numpy as np

from hexapod_ros.app.robot_description import joint_positions
from hexapod_ros.core.kinematics import Datum, KinematicsError
from hexapod_ros.core.tracking import commanded_platform_pose

__all__ = ["RigView"]


class _Throttle:
    """At most one sample per ``period_ns`` of a stream's own clock."""

    def __init__(self, period_ns: int):
        self.period_ns, self.next_ns = int(period_ns), None

    def pick(self, t0_ns: int, sample_rate: float, n: int) -> tuple[int, int] | None:
        """(row, its time) of the block's last sample when it reaches the next slot, else None."""
        if n == 0:
            return None
        t_last = t0_ns + int(round((n - 1) * 1e9 / sample_rate))
        if self.next_ns is not None and t_last < self.next_ns:
            return None
        self.next_ns = t_last + self.period_ns
        return n - 1, t_last


class RigView:
    """See the module docstring; ``setup`` (optional): the set-up whose home and motion datum the setpoints use."""

    def __init__(self, hexapod, rate_hz: float, setup=None):
        self.hexapod, self.setup = hexapod, setup
        self.datum = Datum.of(hexapod)
        self._fb, self._sp = _Throttle(1e9 / rate_hz), _Throttle(1e9 / rate_hz)
        self._last_pose = None
        self.stats = {"feedback_views": 0, "setpoint_views": 0, "kinematics_failures": 0, "last_error": ""}

    def on_feedback(self, t0_ns: int, sample_rate: float, lengths) -> tuple[int, np.ndarray, np.ndarray] | None:
        """(stamp, joint positions in ``joint_names()`` order, platform in base 4 x 4) or None (not due, or lengths
        no pose has: counted)."""
        L = np.asarray(lengths, dtype=float).reshape(-1, 6)
        got = self._fb.pick(t0_ns, sample_rate, L.shape[0])
        if got is None:
            return None
        row, stamp = got
        try:
            q, pose = joint_positions(self.hexapod, L[row], initial=self._last_pose)
        except KinematicsError as exc:
            self.stats["kinematics_failures"] += 1
            self.stats["last_error"] = str(exc)
            self._last_pose = None
            return None
        self._last_pose = pose[None]
        self.stats["feedback_views"] += 1
        return stamp, q, self.datum.platform_pose_in_base(pose[None])[0]

    def on_setpoint(self, t0_ns: int, sample_rate: float, poses) -> tuple[int, np.ndarray] | None:
        """(stamp, commanded platform in base 4 x 4) or None when not due."""
        X = np.asarray(poses, dtype=float).reshape(-1, 6)
        got = self._sp.pick(t0_ns, sample_rate, X.shape[0])
        if got is None:
            return None
        row, stamp = got
        self.stats["setpoint_views"] += 1
        if self.setup is not None:
            return stamp, commanded_platform_pose(self.setup.platform_home_in_base, self.setup.motion_datum_in_platform,
                                                  X[row])
        return stamp, self.datum.platform_pose_in_base(X[row][None])[0]
