"""The bridge's own check of a joint-space trajectory: whoever published it, nothing unchecked reaches the controller.

:meth:`Gate.validate` checks every field of a :class:`Request` before anything uses it (cheap: sizes, rates, the
limits digest), so a malformed message is refused at once with one line. :meth:`Gate.check` then recovers the
motion-datum poses from the received lengths by forward kinematics (Newton on eq. 6 of the paper), verifies that
their inverse kinematics reproduce the lengths, and runs the planner's whole constraint set
(:func:`hexapod_ros.core.limits.check_trajectory`, the same compiled kernels: U-joint angles, yoke clearance, thrust
with the payload, motor speed, stroke, speed, acceleration, continuity; the start against the encoders, in joint
space) on every sample at the received rate. Only then is the trajectory resampled onto the contour segment grid
(:func:`~hexapod_ros.hardware.galil.resample`: linear interpolation of the checked lengths at the controller's
*true* segment time, 2**DT x TM x 1000/1024 us, 1.953125 ms for DT 1 at TM 1000; the end held to the next grid
point), so that the motion plays in real time on the controller's clock.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from hexapod_ros.contract import ACTUATOR_CHANNELS
from hexapod_ros.core.geometry import Hexapod
from hexapod_ros.core.kinematics import Datum, KinematicsError, forward_kinematics, inverse_kinematics, pose_jacobian
from hexapod_ros.core.limits import TrajectoryError, check_trajectory
from hexapod_ros.hardware.galil_segments import resample
from hexapod_ros.hardware.galil_timebase import dt_exponent, servo_period_s

__all__ = ["ACTUATORS", "Request", "Checked", "Refused", "Gate"]

ACTUATORS = ACTUATOR_CHANNELS  # the trajectory's actuator names, in order
FK_CHUNK = 50_000  # samples per forward-kinematics block: bounds the (N, 6, 6) Jacobians to ~15 MB


class Refused(ValueError):
    """A trajectory the bridge will not execute; ``kind`` names the check (``field``, ``digest``, ``ujoint_platform``,
    ...)."""

    def __init__(self, message: str, kind: str = "field"):
        super().__init__(message)
        self.kind = kind


@dataclass
class Request:
    """An ActuatorTrajectory's fields, as received (nothing validated yet)."""

    trajectory_id: object
    actuators: Sequence
    lengths: Sequence
    sample_rate: object
    due_ns: int
    limits_digest: object = ""
    velocities: Sequence = ()
    frame_id: object = "base"
    arrived_ns: int | None = None  # when it arrived (for the triggered status)


@dataclass
class Checked:
    """A trajectory that passed every check: ``lengths`` (N, 6) at ``sample_rate``, ``segments`` (M, 6) on the
    contour segment grid (``segment_s`` apart, the true segment time; the last one the last sample), the poses, the
    check's figures."""

    trajectory_id: str
    lengths: np.ndarray
    segments: np.ndarray
    segment_s: float
    poses: np.ndarray
    sample_rate: float
    due_ns: int
    check_s: float
    message: str


class Gate:
    """Checks trajectories against ``hexapod``'s limits (see the module docstring).

    ``payload`` (:class:`~hexapod_ros.core.dynamics.Payload` or None) is carried in the thrust check;
    ``clearance_table`` is the yoke clearance table (None: the clearance is not checked, say so);
    ``segment_ms`` the contour segment in TM's units (2**DT x TM us), ``sample_time_us`` the controller's TM (set
    from the controller with :meth:`set_timebase`; the true segment, :attr:`segment_s`, follows);
    ``max_duration_s`` and ``max_sample_rate`` bound a message's size;
    ``consistency_tol`` (m) how closely the inverse kinematics of the recovered poses must reproduce the lengths;
    ``start_tolerance_m`` how far sample 0 may be from the encoders' present lengths (default 5.5 counts).
    """

    def __init__(self, hexapod: Hexapod, *, payload=None, clearance_table=None, segment_ms: float = 2.0,
                 max_duration_s: float = 1800.0, max_sample_rate: float = 2000.0, consistency_tol: float = 1e-6,
                 start_tolerance_m: float | None = None, sample_time_us: float = 1000.0):
        for name, v in (("segment_ms", segment_ms), ("max_duration_s", max_duration_s),
                        ("max_sample_rate", max_sample_rate), ("consistency_tol", consistency_tol)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: expected a finite number > 0, got {v!r}")
        self.hexapod = hexapod
        self.digest = hexapod.digest()
        self.payload = payload
        self.table = clearance_table
        self.segment_ms = float(segment_ms)
        self.segment_s = 0.0
        self.set_timebase(sample_time_us)
        self.max_duration_s = float(max_duration_s)
        self.max_sample_rate = float(max_sample_rate)
        self.consistency_tol = float(consistency_tol)
        # the encoders' quantum plus the servo's error at rest: 5 counts, as ContourStreamer's start check
        self.start_tolerance_m = (5.5 / hexapod.actuator.counts_per_metre if start_tolerance_m is None
                                  else float(start_tolerance_m))
        self.datum = Datum.of(hexapod)  # the platform origin: the payload's cg is given in platform axes
        zero = np.zeros((1, 6))
        self._home_lengths = inverse_kinematics(self.datum, zero)[0]
        self._home_jacobian = pose_jacobian(self.datum, zero)[0]

    def set_timebase(self, sample_time_us: float) -> float:
        """The controller's TM (us, ``MG _TM``): the true segment time becomes 2**DT x TM x 1000/1024 us; returns it.
        ValueError when ``segment_ms`` is not 2**n samples of that TM."""
        n = dt_exponent(self.segment_ms, float(sample_time_us))
        self.segment_s = (2 ** n) * servo_period_s(float(sample_time_us))
        return self.segment_s

    # ------------------------------------------------------------------------------------------------ fields
    def validate(self, req: Request) -> int:
        """Every field before use; returns the number of samples or raises :class:`Refused`. Reads sizes only: a
        huge message is refused before it is converted."""
        tid = req.trajectory_id
        if not isinstance(tid, str) or not tid or len(tid) > 128 or not tid.isprintable():
            raise Refused(f"trajectory_id: expected 1 to 128 printable characters, got {str(tid)[:40]!r}")
        if not isinstance(req.frame_id, str) or req.frame_id not in ("", "base"):
            raise Refused(f"header.frame_id: expected 'base' or '', got {str(req.frame_id)[:40]!r}")
        if list(req.actuators) != list(ACTUATORS):
            raise Refused(f"actuators: expected {list(ACTUATORS)}, got {[str(a)[:8] for a in req.actuators][:8]}")
        if req.limits_digest != self.digest:
            raise Refused(f"limits_digest {str(req.limits_digest)[:12] or '(empty)'}... differs from this bridge's "
                          f"hexapod configuration {self.digest[:12]}...: the plan was checked against other limits",
                          "digest")
        rate = req.sample_rate
        if not isinstance(rate, (int, float)) or not math.isfinite(rate) or rate <= 0:
            raise Refused(f"sample_rate: expected a finite number of Hz > 0, got {rate!r}")
        if rate > self.max_sample_rate:
            raise Refused(f"sample_rate: {rate:g} Hz is above this bridge's maximum {self.max_sample_rate:g} Hz")
        if rate < self.hexapod.min_sample_rate:
            raise Refused(f"sample_rate: {rate:g} Hz is below the minimum {self.hexapod.min_sample_rate:g} Hz")
        n_values = len(req.lengths)
        if n_values % 6:
            raise Refused(f"lengths: expected N x 6 values (a1..a6 per sample), got {n_values}")
        n = n_values // 6
        max_n = int(self.max_duration_s * rate) + 1
        if n < 2 or n > max_n:
            raise Refused(f"lengths: {n} samples; expected 2 to {max_n} ({self.max_duration_s:g} s at {rate:g} Hz)")
        if len(req.velocities) not in (0, n_values):
            raise Refused(f"velocities: expected 0 or {n_values} values, got {len(req.velocities)}")
        if not isinstance(req.due_ns, int):
            raise Refused(f"header.stamp: expected a time, got {req.due_ns!r}")
        return n

    # ---------------------------------------------------------------------------------------------- the check
    def poses_of(self, lengths: np.ndarray) -> np.ndarray:
        """Datum poses (N, 6) of lengths (N, 6) by forward kinematics, in blocks, from a linearised first guess;
        :class:`Refused` when they belong to no pose or the poses do not reproduce them."""
        out = np.empty_like(lengths)
        for k in range(0, lengths.shape[0], FK_CHUNK):
            L = lengths[k:k + FK_CHUNK]
            guess = np.linalg.solve(self._home_jacobian, (L - self._home_lengths).T).T
            try:
                P = forward_kinematics(self.datum, L, initial=guess)
            except KinematicsError as exc:
                raise Refused(f"lengths (samples {k} to {k + L.shape[0] - 1}): {exc}", "kinematics") from None
            err = np.abs(inverse_kinematics(self.datum, P) - L)
            if not err.max() <= self.consistency_tol:
                i, j = np.unravel_index(int(np.argmax(err)), err.shape)
                raise Refused(f"sample {k + i}, actuator a{j + 1}: the pose found for the lengths reproduces them "
                              f"only within {err.max():.3g} m (tolerance {self.consistency_tol:g} m)", "kinematics")
            out[k:k + L.shape[0]] = P
        return out

    def check(self, req: Request, current_lengths, segment_s: float | None = None) -> Checked:
        """The whole check (see the module docstring); ``current_lengths`` (6,) the actuators' lengths now (from
        the encoders): the trajectory must start there; ``segment_s`` the controller's true segment time (default
        :attr:`segment_s`). Returns :class:`Checked` or raises :class:`Refused`."""
        t0 = time.perf_counter()
        self.validate(req)
        seg = self.segment_s if segment_s is None else float(segment_s)
        L = np.asarray(req.lengths, dtype=float).reshape(-1, 6)
        bad = ~np.isfinite(L)
        if bad.any():
            k, i = map(int, np.argwhere(bad)[0])
            raise Refused(f"lengths: sample {k}, actuator a{i + 1} is not finite ({L[k, i]!r})")
        act = self.hexapod.actuator
        out = (L < act.min_length) | (L > act.max_length)  # in joint space first: lengths with no pose get a clear line
        if out.any():
            k, i = map(int, np.argwhere(out)[0])
            raise Refused(f"stroke: sample {k} (t = {k / req.sample_rate:.4f} s), actuator a{i + 1}: length "
                          f"{L[k, i]:.6f} m outside the stroke [{act.min_length:.6f}, {act.max_length:.6f}] m",
                          "stroke")
        off = L[0] - np.asarray(current_lengths, dtype=float).reshape(6)
        i = int(np.argmax(np.abs(off)))
        if not abs(off[i]) <= self.start_tolerance_m:
            raise Refused(f"start: sample 0 of actuator a{i + 1} is {off[i] * 1000:.4f} mm from its present length "
                          f"(tolerance {self.start_tolerance_m * 1000:g} mm)", "start")
        P = self.poses_of(L)
        start = P[0]  # the start was checked in joint space just above, against the encoders
        rate = float(req.sample_rate)
        t = np.arange(L.shape[0]) / rate
        try:
            report = check_trajectory(self.hexapod, t, P, payload=self.payload, start_pose=start,
                                      clearance_table=self.table, advise=False)
        except (TrajectoryError, ValueError, ArithmeticError) as exc:
            raise Refused(f"the check could not run: {exc}", "check") from None
        if not report.passed:
            raise Refused(report.message(), report.failed[0].name if report.failed else "check")
        return Checked(req.trajectory_id, L, resample(L, rate, seg), seg, P, rate, req.due_ns,
                       time.perf_counter() - t0, report.message())

    def warm_up(self) -> float:
        """Check a hold at home once (the compiled kernels load or compile now, not in the first request);
        returns the seconds it took."""
        home = np.repeat(self._home_lengths[None], 3, axis=0)
        req = Request("warm-up", ACTUATORS, home.ravel(), 1000.0 / self.segment_ms, 0, self.digest)
        if self.max_sample_rate < req.sample_rate or req.sample_rate < self.hexapod.min_sample_rate:
            req.sample_rate = self.hexapod.min_sample_rate
        try:
            return self.check(req, self._home_lengths).check_s
        except Refused as exc:
            raise ValueError(f"even a hold at home fails the bridge's check: {exc}") from None
