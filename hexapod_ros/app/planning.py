"""What the planner node does, without ROS: turn a request into a checked trajectory or a refusal.

A :class:`Planner` holds the hexapod, the motion datum, the payload, the clearance table and the platform's current
pose (where the last accepted plan ends). :meth:`Planner.plan` takes a target pose, a pose sequence, a sampled
trajectory or a trajectory file, builds minimum-jerk moves where needed, runs the whole-trajectory check, and returns
a :class:`Plan`: accepted with the joint-space trajectory, or refused with the report. Nothing is ever returned for
execution that has not passed the check.
"""
from __future__ import annotations

import uuid
from dataclasses import dataclass, field

import numpy as np

from hexapod_ros.core.geometry import Hexapod
from hexapod_ros.core.kinematics import Datum, _as_poses, actuator_rates
from hexapod_ros.core.limits import SafetyReport, TrajectoryError, check_trajectory, pose_derivatives
from hexapod_ros.core.motion import plan_sequence
from hexapod_ros.io.trajectory import PoseSequence, TrajectoryFileError, read_trajectory_file

__all__ = ["Planner", "Plan", "TARGET", "SEQUENCE", "TRAJECTORY", "FILE"]

TARGET, SEQUENCE, TRAJECTORY, FILE = 0, 1, 2, 3


@dataclass
class Plan:
    accepted: bool
    message: str
    report: SafetyReport | None = None
    trajectory_id: str = ""
    times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    lengths: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    velocities: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    sample_rate: float = 0.0

    @property
    def duration_s(self) -> float:
        return float(self.times[-1] - self.times[0]) if self.times.size else 0.0


class Planner:
    """Plans and checks motions from the platform's current pose (home at start)."""

    def __init__(self, hexapod: Hexapod, datum_in_platform=(0, 0, 0, 0, 0, 0), payload=None,
                 clearance_table=None, sample_rate: float = 1000.0):
        self.hexapod = hexapod
        self.datum_in_platform = tuple(float(v) for v in datum_in_platform)
        self.datum = Datum.of(hexapod, self.datum_in_platform)
        self.payload = payload
        self.table = clearance_table
        self.sample_rate = float(sample_rate)
        self.current_pose = np.zeros(6)
        self.accepted = 0
        self.refused = 0
        self.last_report: SafetyReport | None = None

    def _refuse(self, message: str, report: SafetyReport | None = None) -> Plan:
        self.refused += 1
        self.last_report = report
        return Plan(False, message, report)

    def plan(self, mode: int, *, poses=(), times=(), file: str = "", duration_s: float = 0.0,
             commit: bool = True) -> Plan:
        """Plan a request; with ``commit`` an accepted plan moves :attr:`current_pose` to its end."""
        try:
            if not np.isfinite(duration_s) or duration_s < 0:
                raise TrajectoryError(f"duration_s: expected a number of seconds >= 0 (0: the shortest the limits "
                                      f"allow), got {duration_s}")
            rate = self.sample_rate
            if mode in (TARGET, SEQUENCE):
                if np.size(poses) % 6:
                    raise TrajectoryError(f"poses: expected a multiple of 6 numbers (x y z roll pitch yaw per pose), "
                                          f"got {np.size(poses)}")
                P = _as_poses(np.asarray(poses, dtype=float).reshape(-1, 6) if np.size(poses) else np.zeros((0, 6)))
                if P.shape[0] == 0:
                    raise TrajectoryError("no pose given")
                if mode == TARGET and P.shape[0] != 1:
                    raise TrajectoryError(f"TARGET takes exactly one pose (6 numbers), got {P.shape[0]}")
                t, P, report = self._sequence(P, duration_s)
            elif mode == TRAJECTORY:
                t = np.asarray(times, dtype=float)
                P = np.asarray(poses, dtype=float)
                if P.size != 6 * t.size:
                    raise TrajectoryError(f"poses: expected {6 * t.size} numbers for {t.size} times, got {P.size}")
                P = _as_poses(P.reshape(-1, 6))
                report = self._check(t, P)
                rate = None
            elif mode == FILE:
                if not file:
                    raise TrajectoryFileError("FILE mode needs a file name")
                traj = read_trajectory_file(file)
                if isinstance(traj, PoseSequence):
                    t, P, report = self._sequence(traj.poses, duration_s or traj.move_time_s)
                else:
                    t, P = traj.times, traj.poses
                    report = self._check(t, P)
                    rate = None
            else:
                raise TrajectoryError(f"unknown mode {mode} (0 TARGET, 1 SEQUENCE, 2 TRAJECTORY, 3 FILE)")
        except (TrajectoryError, TrajectoryFileError, ValueError) as exc:
            return self._refuse(f"bad request: {exc}")
        self.last_report = report
        if not report.passed:
            return self._refuse(report.message(), report)
        dt = np.diff(t)
        if rate is None:  # a sampled trajectory: its own rate, rounded off the float noise of 1 / median(dt)
            rate = float(f"{1.0 / float(np.median(dt)):.12g}")
        if np.abs(dt * rate - 1.0).max() > 1e-3:
            return self._refuse("bad request: the controller needs uniformly sampled trajectories "
                                f"(sample intervals range {dt.min():.6g} to {dt.max():.6g} s)", report)
        v, a = pose_derivatives(t, P)
        lengths, ldot, _ = actuator_rates(self.datum, P, v, a)
        plan = Plan(True, report.message(), report, uuid.uuid4().hex[:12], t - t[0], P, lengths, ldot, rate)
        self.accepted += 1
        if commit:
            self.current_pose = P[-1].copy()
        return plan

    def _check(self, t, P) -> SafetyReport:
        return check_trajectory(self.hexapod, t, P, datum_in_platform=self.datum_in_platform, payload=self.payload,
                                start_pose=self.current_pose, clearance_table=self.table)

    def _sequence(self, P, duration_s):
        return plan_sequence(self.hexapod, P, start_pose=self.current_pose, sample_rate=self.sample_rate,
                             duration=duration_s, datum_in_platform=self.datum_in_platform, payload=self.payload,
                             clearance_table=self.table)
