"""What the planner node does, without ROS: turn a request into a checked trajectory or a refusal.

A :class:`Planner` holds the hexapod, the motion datum, the payload, the clearance table and the platform's current
pose (where the last accepted plan ends). :meth:`Planner.plan` takes a target pose, a pose sequence, a sampled
trajectory or a trajectory file, builds minimum-jerk moves where needed, runs the whole-trajectory check, and returns
a :class:`Plan`: accepted with the joint-space trajectory, or refused with the report. Nothing is ever returned for
execution that has not passed the check. :func:`configure_planner` builds one from the planner node's parameters.
"""
from __future__ import annotations

import math
import time
import uuid
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np

from hexapod_ros.core.geometry import Hexapod
from hexapod_ros.core.kinematics import Datum, _as_poses, actuator_rates
from hexapod_ros.core.limits import SafetyReport, TrajectoryError, check_trajectory, pose_derivatives
from hexapod_ros.core.motion import plan_sequence
from hexapod_ros.io.clearance_file import table_for_hexapod
from hexapod_ros.io.config import ConfigError
from hexapod_ros.io.hexapod_file import load_hexapod
from hexapod_ros.io.setup import check_setup_matches, load_setup
from hexapod_ros.io.trajectory import PoseSequence, TrajectoryFileError, read_trajectory_file

__all__ = ["Planner", "Plan", "TARGET", "SEQUENCE", "TRAJECTORY", "FILE", "PlannerConfigError", "configure_planner",
           "MAX_SAMPLE_RATE_HZ"]

TARGET, SEQUENCE, TRAJECTORY, FILE = 0, 1, 2, 3

#: Fastest sample rate planned: the bridge's ``max_sample_rate`` (hexapod_ros/app/bridge/gate.py, 2000 Hz).
MAX_SAMPLE_RATE_HZ = 2000.0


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


class PlannerConfigError(ValueError):
    """A planner setting (or a file it names) that is missing, malformed or out of range; names the parameter."""


def configure_planner(p: Mapping, *, log: Callable[[str], None] = print,
                      debug: Callable[[str], None] = lambda _: None) -> tuple[Planner, str]:
    """The :class:`Planner` of the planner node's parameters ``p`` (``hexapod_config``, ``setup_file``,
    ``sample_rate``, ``block_size``, ``start_delay_s``, ``use_clearance``, ``diagnostics_period_s``), checked,
    loaded and warmed up (the first check compiles or loads the checker's kernels); returns it with a one-line
    description of the set-up. Raises :class:`PlannerConfigError` naming the parameter."""
    rate = p["sample_rate"]
    if not (math.isfinite(rate) and rate > 0):
        raise PlannerConfigError(f"parameter 'sample_rate': expected a finite number of Hz > 0, got {rate!r}")
    if rate > MAX_SAMPLE_RATE_HZ:
        raise PlannerConfigError(f"parameter 'sample_rate': expected at most {MAX_SAMPLE_RATE_HZ:g} Hz (the bridge "
                                 f"refuses faster trajectories), got {rate:g}")
    for name in ("start_delay_s", "diagnostics_period_s"):
        v = p[name]
        ok = math.isfinite(v) and (v >= 0 if name == "start_delay_s" else v > 0) and v <= 3600.0
        if not ok:
            raise PlannerConfigError(f"parameter '{name}': expected a finite number of seconds "
                                     f"{'>= 0' if name == 'start_delay_s' else '> 0'} and at most 3600, got {v!r}")
    try:
        hexapod = load_hexapod(p["hexapod_config"] or None)
    except (ConfigError, OSError) as exc:
        raise PlannerConfigError(f"parameter 'hexapod_config': {exc}") from exc
    if rate < hexapod.min_sample_rate:
        raise PlannerConfigError(f"parameter 'sample_rate': {rate:g} Hz is below the controller's minimum "
                                 f"{hexapod.min_sample_rate:g} Hz (hexapod.trajectory.min_sample_rate)")
    if not 1 <= p["block_size"] <= rate:
        raise PlannerConfigError(f"parameter 'block_size': expected a whole number from 1 to {rate:g} (one second "
                                 f"of samples), got {p['block_size']}")
    datum, payload = (0.0,) * 6, None
    desc = "datum at the platform origin, no payload"
    if p["setup_file"]:
        try:
            setup = load_setup(p["setup_file"])
            check_setup_matches(setup, hexapod, p["setup_file"])
        except (ConfigError, OSError) as exc:
            raise PlannerConfigError(f"parameter 'setup_file': {exc}") from exc
        datum, payload = tuple(float(v) for v in setup.motion_datum_in_platform), setup.payload
        desc = f"set-up {p['setup_file']} (payload {payload.mass:g} kg)"
    table = None
    if p["use_clearance"]:
        log("loading the yoke clearance table (built and cached on first use, ~30 s)")
        try:
            table = table_for_hexapod(hexapod, progress=False)
        except (OSError, ValueError) as exc:
            raise PlannerConfigError(f"parameter 'use_clearance': cannot load or build the table: {exc}") from exc
    planner = Planner(hexapod, datum_in_platform=datum, payload=payload, clearance_table=table, sample_rate=rate)
    # Warm up now rather than in the first request: a hold at home, not committed (the planner's pose stays home).
    t0 = time.monotonic()
    warm = planner.plan(TARGET, poses=np.zeros(6), commit=False)
    if not warm.accepted:
        raise PlannerConfigError(f"parameters 'hexapod_config' / 'setup_file': even a hold at home fails the "
                                 f"check with {desc}: {warm.message}")
    debug(f"planner warmed up in {time.monotonic() - t0:.2f} s")
    return planner, desc
