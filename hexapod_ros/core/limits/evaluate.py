"""Every limit of the hexapod checked at every sample of a trajectory, with the compiled kernels (paper, figure 4,
"Simulate Motions" and "Check Constraints"): the worst value of each constraint, where and when, without advice."""
from __future__ import annotations

import math

import numpy as np

from hexapod_ros.contract import DOFS
from hexapod_ros.core import _fast
from hexapod_ros.core.dynamics import GRAVITY, Payload
from hexapod_ros.core.geometry import Hexapod
from hexapod_ros.core.kinematics import Datum, KinematicsError, _as_poses
from hexapod_ros.core.limits.motions import platform_loads
from hexapod_ros.core.limits.report import ConstraintResult, SafetyReport, TrajectoryError

__all__ = ["evaluate_trajectory"]


class _Worst:
    """The worst value of one constraint over a trajectory: where, when, and how many samples are beyond the limit."""

    def __init__(self, larger_is_worse: bool):
        self.sign = 1.0 if larger_is_worse else -1.0
        self.value = -math.inf
        self.index = None
        self.where = None
        self.violations = 0
        self.first = None

    @classmethod
    def of(cls, values: np.ndarray, where: np.ndarray, bad: np.ndarray, larger_is_worse: bool, offset: int = 0):
        """From per-sample worst values (N,), which actuator/joint gave each (N,), and the samples beyond the limit."""
        w = cls(larger_is_worse)
        i = int(np.argmax(w.sign * values))
        w.value, w.index, w.where = float(w.sign * values[i]), offset + i, int(where[i])
        w.violations = int(bad.sum())
        if w.violations:
            w.first = offset + int(np.argmax(bad))
        return w

    @property
    def worst(self) -> float:
        return self.sign * self.value


def evaluate_trajectory(hexapod: Hexapod, times, poses, *, datum_in_platform=(0, 0, 0, 0, 0, 0),
                        payload: Payload | None = None, external_wrench=None, start_pose=None,
                        clearance_table=None) -> SafetyReport:
    """Check a whole trajectory against every limit of ``hexapod`` (see :data:`~hexapod_ros.core.limits.CONSTRAINTS`),
    without the advice of :func:`~hexapod_ros.core.limits.check_trajectory` (what to change when it fails).

    ``times`` (N,) s; ``poses`` (N, 6) datum poses relative to home; ``start_pose`` the platform's pose before the
    trajectory (default: home), which the first sample must match; ``external_wrench`` (N, 6) a load about the datum
    in its home axes (e.g. hydrodynamic). Raises :class:`TrajectoryError` for input that cannot be checked at all.
    """
    try:
        P = _as_poses(poses)
    except KinematicsError as exc:
        raise TrajectoryError(str(exc)) from exc
    t = np.asarray(times, dtype=float)
    if t.ndim != 1 or t.shape[0] != P.shape[0]:
        raise TrajectoryError(f"times: expected shape ({P.shape[0]},) to match the poses, got {t.shape}")
    if not np.isfinite(t).all():
        raise TrajectoryError(f"times: {int((~np.isfinite(t)).sum())} sample time(s) are not finite")
    if P.shape[0] < 2:
        raise TrajectoryError(f"a trajectory needs at least 2 samples, got {P.shape[0]}")
    if external_wrench is not None:
        external_wrench = np.asarray(external_wrench, dtype=float)
        if external_wrench.shape != P.shape or not np.isfinite(external_wrench).all():
            raise TrajectoryError(f"external_wrench: expected finite values of shape {P.shape}")
    datum = Datum.of(hexapod, datum_in_platform)
    h = hexapod
    act = h.actuator
    n = P.shape[0]
    results = {}

    dt = np.diff(t)
    nonmono = dt <= 0
    results["time"] = ConstraintResult(
        "time", not nonmono.any(), float(dt.min()), 0.0, float(dt.min()), "s", index=int(np.argmin(dt)) + 1,
        time_s=float(t[int(np.argmin(dt)) + 1]), violations=int(nonmono.sum()),
        first_violation_s=float(t[int(np.argmax(nonmono)) + 1]) if nonmono.any() else None,
        advice="sample times must increase strictly" if nonmono.any() else "")
    slow = float(1.0 / dt.max()) if dt.max() > 0 else 0.0
    rate_ok = slow >= h.min_sample_rate * (1.0 - 1e-9)  # 1 / dt of an exact 100 Hz grid is 99.99999999999991
    slow_iv = 1.0 / np.where(dt > 0, dt, np.inf) < h.min_sample_rate * (1.0 - 1e-9)
    results["sample_rate"] = ConstraintResult(
        "sample_rate", rate_ok, slow, h.min_sample_rate, slow - h.min_sample_rate, "Hz",
        index=int(np.argmax(dt)) + 1, time_s=float(t[int(np.argmax(dt)) + 1]), violations=int(slow_iv.sum()),
        first_violation_s=float(t[int(np.argmax(slow_iv)) + 1]) if slow_iv.any() else None,
        advice="" if rate_ok else f"resample at {h.min_sample_rate:g} Hz or faster")
    if nonmono.any():
        # Derivatives are meaningless on a non-monotonic time base: report only the time checks.
        return _finish(h, results, n, float(t[-1] - t[0]), None, None)

    start = np.zeros(6) if start_pose is None else _as_poses(start_pose, "start_pose")[0]
    off = np.abs(P[0] - start)
    j = int(np.argmax(off))
    results["start"] = ConstraintResult(
        "start", bool(off.max() <= h.start_tolerance), float(off.max()), h.start_tolerance,
        float(h.start_tolerance - off.max()), "m|rad", index=0, time_s=float(t[0]),
        where=DOFS[j],
        advice="" if off.max() <= h.start_tolerance else "begin the trajectory at the platform's current pose")

    W = _fast._stencil(t, 2)
    V, A = _fast.central_derivatives(t, P, 2, W)
    loads = platform_loads(datum, payload)
    L_all = np.empty((n, 6))
    stats = np.empty((n, 8))
    idx = np.zeros((n, 6), dtype=np.int64)
    w_ab = np.cross(datum.ab_normal, datum.ab_axis)
    w_cd = np.cross(datum.cd_normal, datum.cd_axis)
    has_table = clearance_table is not None
    _fast.check_kernel(
        P, V, A, datum.s, datum.b, datum.ab_axis, w_ab, datum.ab_normal, datum.cd_axis, w_cd, datum.cd_normal,
        np.array([ld[0] for ld in loads], dtype=float).reshape(-1),
        np.array([ld[1] for ld in loads], dtype=float).reshape(-1, 3),
        np.array([ld[2] for ld in loads], dtype=float).reshape(-1, 3, 3),
        datum.M.T @ np.array([0.0, 0.0, -GRAVITY]),
        external_wrench if external_wrench is not None else np.zeros((1, 6)), external_wrench is not None,
        clearance_table.values if has_table else np.zeros((2, 2)),
        1.0 / clearance_table.step_rad if has_table else 1.0, has_table, _fast.ATAN_COEF, _fast._PAD,
        h.ab_max_angle, h.cd_max_angle,
        L_all, stats, idx)
    trackers = {
        "stroke_hi": _Worst.of(stats[:, 0], idx[:, 0], stats[:, 0] > act.max_length, True),
        "stroke_lo": _Worst.of(stats[:, 1], idx[:, 1], stats[:, 1] < act.min_length, False),
        "thrust": _Worst.of(stats[:, 2], idx[:, 2], stats[:, 2] > act.max_thrust, True),
        "ujoint_base": _Worst.of(stats[:, 3], idx[:, 3], stats[:, 3] > 1.0, True),  # angle / its axis' limit
        "ujoint_platform": _Worst.of(stats[:, 4], idx[:, 4], stats[:, 4] > 1.0, True),
        "clearance": (_Worst.of(stats[:, 5], idx[:, 5], stats[:, 5] < h.min_clearance, False)
                      if has_table else _Worst(False)),
    }
    ext3 = np.empty((n, 3))
    idx3 = np.zeros((n, 3), dtype=np.int64)
    _fast.rate_extremes(W, L_all, 2, ext3, idx3)
    rpm_per_mps = 60.0 / act.screw_lead
    sp, ac, st = ext3[:, 0], ext3[:, 1], ext3[1:, 2]
    trackers["speed"] = _Worst.of(sp, idx3[:, 0], sp > act.max_speed, True)
    trackers["motor_speed"] = _Worst.of(sp * rpm_per_mps, idx3[:, 0], sp * rpm_per_mps > act.max_motor_rpm, True)
    trackers["acceleration"] = _Worst.of(ac, idx3[:, 1], ac > act.max_acceleration, True)
    trackers["continuity"] = _Worst.of(st, idx3[1:, 2], st > h.max_step, True, offset=1)
    speed_limit = act.max_speed

    def at(tr):
        return (tr.index, float(t[tr.index]) if tr.index is not None else None,
                float(t[tr.first]) if tr.first is not None else None)

    hi, lo = trackers["stroke_hi"], trackers["stroke_lo"]
    m_hi, m_lo = act.max_length - hi.worst, lo.worst - act.min_length
    tr, lim, margin = (hi, act.max_length, m_hi) if m_hi < m_lo else (lo, act.min_length, m_lo)
    i, ti, tf = at(tr)
    results["stroke"] = ConstraintResult(
        "stroke", hi.violations + lo.violations == 0, tr.worst, lim, margin, "m", i, ti, f"actuator {tr.where + 1}",
        hi.violations + lo.violations, tf)
    for name, limit, unit, label in (
        ("speed", speed_limit, "m/s", "actuator"), ("acceleration", act.max_acceleration, "m/s^2", "actuator"),
        ("thrust", act.max_thrust, "N", "actuator"), ("continuity", h.max_step, "m", "actuator"),
    ):
        tr = trackers[name]
        i, ti, tf = at(tr)
        results[name] = ConstraintResult(name, tr.violations == 0, tr.worst, limit, limit - tr.worst, unit, i, ti,
                                         f"{label} {tr.where + 1}", tr.violations, tf)
    tr = trackers["motor_speed"]
    i, ti, tf = at(tr)
    results["motor_speed"] = ConstraintResult(
        "motor_speed", tr.violations == 0, tr.worst, act.max_motor_rpm, act.max_motor_rpm - tr.worst, "rpm",
        i, ti, f"motor {tr.where + 1}", tr.violations, tf)
    for name, limits, joint, col in (("ujoint_base", h.ab_max_angle, "AB", 6),
                                     ("ujoint_platform", h.cd_max_angle, "CD", 7)):
        tr = trackers[name]
        i, ti, tf = at(tr)
        leg, axis = divmod(tr.where, 2)
        worst, limit = float(stats[tr.index, col]), float(limits[axis])
        results[name] = ConstraintResult(name, tr.violations == 0, worst, limit, limit - worst, "rad", i, ti,
                                         f"joint {joint}{leg + 1} ({'first' if axis == 0 else 'second'} axis)",
                                         tr.violations, tf)
    tr = trackers["clearance"]
    if tr.index is not None:
        i, ti, tf = at(tr)
        joint = f"AB{tr.where + 1}" if tr.where < 6 else f"CD{tr.where - 5}"
        results["clearance"] = ConstraintResult("clearance", tr.violations == 0, tr.worst, h.min_clearance,
                                                tr.worst - h.min_clearance, "m", i, ti, f"yokes of joint {joint}",
                                                tr.violations, tf)
    return _finish(h, results, n, float(t[-1] - t[0]), None, None)


def _finish(h, results, n, duration, scale, tscale) -> SafetyReport:
    passed = all(r.passed for r in results.values())
    return SafetyReport(passed, n, duration, results, scale, tscale, h.digest())
