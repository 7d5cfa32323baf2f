"""The whole-trajectory safety check: the paper's "Simulate Motions" and "Check Constraints" (figure 4).

:func:`check_trajectory` takes a sampled trajectory of motion-datum poses and, at every sample, computes the
actuator lengths (eq. 6), speeds and accelerations, motor speeds, both U-joint angles of every actuator, the yoke
clearance of every U-joint (from the lookup table), and the actuator forces (eqs. 7 and 8). It returns a
:class:`SafetyReport` holding, per constraint, pass or fail, the worst value, its limit, when and where it occurs,
and the margin; a failing report also says what to change (the largest amplitude scale that would pass, or how much
slower the motion must be).

The platform is taken to be at rest, at the trajectory's first pose, before the first sample and at the last pose
after the last one: a trajectory that starts or ends moving is caught by the acceleration limit.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field

import numpy as np

from hexapod_ros.core.dynamics import GRAVITY, Payload, leg_force_matrix, rigid_body_load, solve_leg_forces
from hexapod_ros.core.geometry import Hexapod
from hexapod_ros.core.kinematics import (Datum, KinematicsError, _as_poses, angular_acceleration,
                                         angular_velocity, inverse_kinematics, rotation_matrix, ujoint_angles)

__all__ = ["CONSTRAINTS", "ConstraintResult", "SafetyReport", "TrajectoryError", "check_trajectory",
           "search_scale", "ScaleSearch", "margin_of", "UNSCALABLE",
           "motion_arrays", "pose_derivatives", "simulate_motions", "static_constraints"]

# name: (unit, what is limited)
CONSTRAINTS = {
    "time": ("s", "sample times strictly increasing"),
    "sample_rate": ("Hz", "slowest sample rate"),
    "start": ("m|rad", "first sample at the platform's current pose"),
    "continuity": ("m", "largest actuator length change between two samples"),
    "stroke": ("m", "actuator length within the stroke (limit switches)"),
    "speed": ("m/s", "actuator speed"),
    "acceleration": ("m/s^2", "actuator acceleration"),
    "motor_speed": ("rpm", "motor speed"),
    "thrust": ("N", "actuator axial force"),
    "ujoint_base": ("rad", "base (AB) U-joint angles"),
    "ujoint_platform": ("rad", "platform (CD) U-joint angles"),
    "clearance": ("m", "distance between the two yokes of a U-joint"),
}
_SCALABLE = {"stroke", "speed", "acceleration", "motor_speed", "thrust", "ujoint_base", "ujoint_platform",
             "clearance", "continuity", "start"}


class TrajectoryError(ValueError):
    """A trajectory that cannot be checked at all: wrong shape, non-finite values, too few samples."""


@dataclass
class ConstraintResult:
    """One constraint over the whole trajectory. ``margin`` > 0 means inside the limit (in the constraint's unit)."""

    name: str
    passed: bool
    worst: float
    limit: float
    margin: float
    unit: str
    index: int | None = None
    time_s: float | None = None
    where: str | None = None
    violations: int = 0
    first_violation_s: float | None = None
    advice: str = ""


@dataclass
class SafetyReport:
    passed: bool
    n_samples: int
    duration_s: float
    results: dict = field(default_factory=dict)
    max_amplitude_scale: float | None = None
    min_time_scale: float | None = None
    limits_digest: str = ""

    @property
    def failed(self) -> list:
        return [r for r in self.results.values() if not r.passed]

    def message(self) -> str:
        """One line for the operator: what failed, where, and what to change."""
        if self.passed:
            return f"safe: all {len(self.results)} constraints pass over {self.n_samples} samples"
        parts = []
        for r in self.failed:
            at = f" at t={r.time_s:.3f} s" if r.time_s is not None else ""
            wh = f" on {r.where}" if r.where else ""
            parts.append(f"{r.name} {_fmt(r.worst, r.unit)} vs limit {_fmt(r.limit, r.unit)}{wh}{at}")
        hint = []
        if self.max_amplitude_scale is not None:
            hint.append(f"scale the amplitude by at most {self.max_amplitude_scale:.3f}")
        if self.min_time_scale is not None:
            hint.append(f"or slow the motion down by a factor of {self.min_time_scale:.3f}")
        tips = "; ".join(filter(None, [r.advice for r in self.failed]))
        return ("REFUSED: " + "; ".join(parts) + (". To pass: " + " ".join(hint) if hint else "")
                + (f". {tips}" if tips else ""))

    def table(self) -> str:
        rows = [f"{'constraint':16s} {'result':6s} {'worst':>14s} {'limit':>14s} {'margin':>14s}  where / when"]
        for r in self.results.values():
            wh = " ".join(filter(None, [r.where or "", f"t={r.time_s:.3f} s" if r.time_s is not None else ""]))
            rows.append(f"{r.name:16s} {'pass' if r.passed else 'FAIL':6s} {_fmt(r.worst, r.unit):>14s} "
                        f"{_fmt(r.limit, r.unit):>14s} {_fmt(r.margin, r.unit):>14s}  {wh}")
        rows.append(self.message())
        return "\n".join(rows)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["message"] = self.message()
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), default=_json_default)


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(type(o))


def _fmt(v: float, unit: str) -> str:
    if v is None or not np.isfinite(v):
        return str(v)
    if unit == "rad":
        return f"{math.degrees(v):.2f} deg"
    if unit == "m":
        return f"{v * 1000:.2f} mm"
    return f"{v:.4g} {unit}"


def pose_derivatives(times: np.ndarray, poses: np.ndarray, pad: int = 2):
    """First and second time derivatives of sampled poses, second-order finite differences.

    The trajectory is padded with ``pad`` samples at rest at each end (same spacing as the end intervals), so that
    a trajectory that starts or stops moving shows the acceleration that the platform would really need.
    """
    t = np.asarray(times, dtype=float)
    n = t.size
    if n < 2:
        return np.zeros_like(poses), np.zeros_like(poses)
    dt0, dt1 = t[1] - t[0], t[-1] - t[-2]
    tp = np.concatenate([t[0] - dt0 * np.arange(pad, 0, -1), t, t[-1] + dt1 * np.arange(1, pad + 1)])
    pp = np.concatenate([np.repeat(poses[:1], pad, 0), poses, np.repeat(poses[-1:], pad, 0)])
    v = np.gradient(pp, tp, axis=0, edge_order=2)
    a = np.gradient(v, tp, axis=0, edge_order=2)
    return v[pad:-pad], a[pad:-pad]


def _block(datum: Datum, P, V, A, loads=(), external_wrench=None, clearance_table=None, precondition=None,
           forces: bool = True):
    """The numpy reference of "Simulate Motions" for a block of N poses (paper, figure 4), built from the
    kinematics and dynamics functions; the compiled kernels of :mod:`hexapod_ros.core._fast` are tested against it.

    ``V`` and ``A`` are the poses' first and second time derivatives. Returns ``lengths`` (N, 6); ``ab``, ``cd``
    (N, 6, 2) the (alpha, beta) angles of every base and platform U-joint; ``force`` (N, 6) the actuator forces of
    eq. 8 (positive in tension); ``clearance`` (N, 12) the yoke clearances, AB joints then CD joints (only with a
    table).
    """
    L, lhat, R = inverse_kinematics(datum, P, return_vectors=True)
    ab, cd = ujoint_angles(datum, lhat, R)
    out = dict(lengths=L, ab=ab, cd=cd)
    if clearance_table is not None:
        out["clearance"] = np.concatenate([clearance_table.lookup(ab[..., 0], ab[..., 1]),
                                           clearance_table.lookup(cd[..., 0], cd[..., 1])], axis=1)
    if not forces:
        return out
    # eqs. 7-8: the load on the platform about the datum, in the datum's home axes
    wrench = np.zeros((P.shape[0], 6))
    if loads:
        w = angular_velocity(P[:, 3:], V[:, 3:])
        al = angular_acceleration(P[:, 3:], V[:, 3:], A[:, 3:])
        g = datum.M.T @ np.array([0.0, 0.0, -GRAVITY])
        for mass, cg, inertia in loads:
            wrench += rigid_body_load(mass, cg, inertia, R, w, al, A[:, :3], g)
    if external_wrench is not None:
        wrench += np.asarray(external_wrench, dtype=float)
    r = np.matmul(R, datum.s.T).transpose(0, 2, 1)  # the platform joints relative to the datum
    out["force"] = solve_leg_forces(leg_force_matrix(lhat, r), wrench, precondition)
    return out


def motion_arrays(datum: Datum, poses, pose_dot, pose_ddot, *, loads=(), external_wrench=None,
                  clearance_table=None, precondition=None):
    """Everything "Simulate Motions" computes for a block of poses (see :func:`_block`), as arrays."""
    P = _as_poses(poses)
    return _block(datum, P, np.asarray(pose_dot, float), np.asarray(pose_ddot, float), loads, external_wrench,
                  clearance_table, precondition)


def _loads(datum: Datum, payload: Payload | None):
    """Platform and payload as (mass, cg relative to the datum in datum axes, inertia at cg in datum axes)."""
    h = datum.hexapod
    RD = rotation_matrix(datum.datum_in_platform[3:])
    tD = datum.datum_in_platform[:3]
    out = []
    if h.platform_mass > 0:
        out.append((h.platform_mass, RD.T @ (h.platform_cg - tD), RD.T @ h.platform_inertia @ RD))
    if payload is not None and payload.mass > 0:
        out.append((payload.mass, RD.T @ (np.asarray(payload.cg_in_platform) - tD),
                    np.asarray(payload.inertia_at_cg, dtype=float)))
    return out


def _home_precondition(datum: Datum) -> np.ndarray:
    z = np.zeros((1, 6))
    R = rotation_matrix(z[:, 3:])
    r = np.matmul(R, datum.s.T).transpose(0, 2, 1)
    legs = r - datum.b[None]
    lhat = legs / np.linalg.norm(legs, axis=-1, keepdims=True)
    return np.linalg.inv(leg_force_matrix(lhat, r)[:, :, 0])


def length_derivatives(times: np.ndarray, lengths: np.ndarray, pad: int = 2):
    """Actuator speeds and accelerations (N, 6) by second-order finite differences of the lengths.

    As in :func:`pose_derivatives`, the platform is at rest before the first and after the last sample.
    """
    return pose_derivatives(times, lengths, pad)


def simulate_motions(datum: Datum, times, poses, *, payload=None, external_wrench=None, clearance_table=None):
    """All per-sample arrays for a whole trajectory, for plots and tests: those of :func:`motion_arrays` plus
    ``speed`` and ``acceleration`` (N, 6) of every actuator."""
    P = _as_poses(poses)
    t = np.asarray(times, dtype=float)
    v, a = pose_derivatives(t, P)
    out = motion_arrays(datum, P, v, a, loads=_loads(datum, payload), external_wrench=external_wrench,
                        clearance_table=clearance_table, precondition=_home_precondition(datum))
    out["speed"], out["acceleration"] = length_derivatives(t, out["lengths"])
    return out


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


def static_constraints(datum: Datum, poses, clearance_table=None) -> dict:
    """Per-pose booleans (N,) for the pose-only limits: ``stroke``, ``ujoint_base``, ``ujoint_platform`` and
    ``clearance`` (the last only with a table). Used for the range of motion (no speeds, no loads)."""
    P = _as_poses(poses)
    m = _block(datum, P, None, None, clearance_table=clearance_table, forces=False)
    h = datum.hexapod
    out = {
        "stroke": ((m["lengths"] >= h.actuator.min_length) & (m["lengths"] <= h.actuator.max_length)).all(1),
        "ujoint_base": (np.abs(m["ab"]) <= h.ab_max_angle).all((1, 2)),  # (N, 6, 2) against (2,)
        "ujoint_platform": (np.abs(m["cd"]) <= h.cd_max_angle).all((1, 2)),
    }
    if "clearance" in m:
        out["clearance"] = (m["clearance"] >= h.min_clearance).all(1)
    return out


def check_trajectory(hexapod: Hexapod, times, poses, *, datum_in_platform=(0, 0, 0, 0, 0, 0),
                     payload: Payload | None = None, external_wrench=None, start_pose=None,
                     clearance_table=None, advise: bool = True) -> SafetyReport:
    """Check a whole trajectory against every limit of ``hexapod`` (see :data:`CONSTRAINTS`).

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
        where=("x", "y", "z", "roll", "pitch", "yaw")[j],
        advice="" if off.max() <= h.start_tolerance else "begin the trajectory at the platform's current pose")

    from hexapod_ros.core import _fast  # compiled kernels (numba), imported on first use

    W = _fast._stencil(t, 2)
    V, A = _fast.central_derivatives(t, P, 2, W)
    loads = _loads(datum, payload)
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
    report = _finish(h, results, n, float(t[-1] - t[0]), None, None)
    if advise and not report.passed:
        report.max_amplitude_scale, report.min_time_scale = _advice(
            hexapod, t, P, report, datum_in_platform, payload, external_wrench, start_pose, clearance_table)
    return report


def _finish(h, results, n, duration, scale, tscale) -> SafetyReport:
    passed = all(r.passed for r in results.values())
    return SafetyReport(passed, n, duration, results, scale, tscale, h.digest())


# constraints that no amplitude scale can fix (they do not depend on the poses' size)
UNSCALABLE = frozenset({"time", "sample_rate"})


@dataclass
class ScaleSearch:
    """Result of :func:`search_scale`: ``scale`` passes (0 if none does), ``capped`` when ``max_scale`` passed
    (the true largest scale is larger), ``checks`` the number of trajectory checks run, ``reason`` why the
    search stopped early (a constraint no scale fixes)."""

    scale: float
    capped: bool = False
    checks: int = 0
    reason: str = ""


def margin_of(report: SafetyReport) -> float:
    """The report's smallest margin relative to its limit over the amplitude-driven constraints: >= 0 when they
    all pass, < 0 when one fails. Each margin is close to linear in the amplitude scale (lengths, rates, forces and
    angles move in proportion to a small motion), which is what lets :func:`search_scale` interpolate."""
    vals = [r.margin / (abs(r.limit) if r.limit else 1.0) for r in report.results.values()
            if r.name not in UNSCALABLE and r.margin is not None and math.isfinite(r.margin)]
    return min(vals) if vals else math.inf


def _first_root(ra: SafetyReport, rb: SafetyReport, sa: float, sb: float) -> float:
    """The smallest scale at which a constraint's margin, interpolated linearly between the reports at ``sa`` and
    ``sb`` (each constraint on its own, in its own unit), reaches zero; NaN if no margin decreases."""
    roots = []
    for name, a in ra.results.items():
        b = rb.results.get(name)
        if name in UNSCALABLE or b is None or a.margin is None or b.margin is None:
            continue
        ma, mb = float(a.margin), float(b.margin)
        if math.isfinite(ma) and math.isfinite(mb) and mb < ma:
            roots.append(sa + (sb - sa) * ma / (ma - mb))
    return min(roots) if roots else math.nan


def search_scale(hexapod, t, poses, check_kwargs=None, tol: float = 1e-3, *, max_scale: float = 64.0,
                 min_scale: float = 1e-6, guess: float | None = None,
                 known: dict | None = None, center=None) -> ScaleSearch:
    """The largest amplitude scale that passes, with the details (see :func:`largest_passing_scale`).

    A safeguarded secant between the largest passing and the smallest failing scale found so far (or, while none
    fails, extrapolating from the two largest passing ones): each step checks the smallest scale at which one
    constraint's margin, interpolated linearly, reaches zero, kept at least ``tol / 2`` (relative)
    inside the bracket so that the bracket closes, and falls back to bisection (or to doubling while no failing
    scale is known) when the interpolation is of no use. Pass or fail is always the check's own verdict.
    Typically 4 to 7 checks. ``known`` maps scales already checked to their :class:`SafetyReport`, e.g.
    ``{1.0: report}``; ``guess`` is the first scale tried after 0 and 1. The motion is scaled about ``center``
    (default home): ``center + s * (poses - center)``.
    """
    kw = dict(check_kwargs or {})
    kw.pop("advise", None)
    P = np.asarray(poses, dtype=float)
    C = np.zeros(6) if center is None else np.asarray(center, dtype=float).reshape(6)
    reports: dict = {float(k): v for k, v in (known or {}).items()}
    n_checks = [0]

    def check(s: float) -> SafetyReport:
        if s not in reports:
            n_checks[0] += 1
            reports[s] = check_trajectory(hexapod, t, C + s * (P - C), advise=False, **kw)
        return reports[s]

    def done(scale, capped=False, reason=""):
        return ScaleSearch(float(scale), capped, n_checks[0], reason)

    first = check(min(1.0, max_scale))
    if not first.passed:
        fixed = sorted({r.name for r in first.failed} & UNSCALABLE)
        if fixed:
            return done(0.0, reason=f"{', '.join(fixed)} fails at any amplitude")
    rest = check(0.0)
    if not rest.passed:
        return done(0.0, reason="fails even at rest (scale 0)")
    # bracket: lo passes, hi fails (None while no failing scale is known); g the margins
    passing = sorted(s for s, r in reports.items() if r.passed)
    failing = sorted(s for s, r in reports.items() if not r.passed)
    lo = passing[-1]
    hi = failing[0] if failing else None
    prev = passing[-2] if len(passing) > 1 else None  # a second passing point to extrapolate from
    candidate = float(guess) if guess is not None and guess > 0 and math.isfinite(guess) else None
    stuck = 0  # consecutive steps that moved the same end of the bracket
    last_side = None
    for _ in range(60):
        if hi is None and lo >= max_scale:
            return done(max_scale, capped=True)
        if hi is not None and hi - lo <= tol * hi:
            return done(lo)
        if candidate is None:
            if hi is not None:
                c = _first_root(reports[lo], reports[hi], lo, hi)
                if stuck >= 3 or not math.isfinite(c):
                    c = 0.5 * (lo + hi)  # the interpolation keeps landing on one side: bisect
                gap = 0.5 * tol * hi
                c = min(max(c, lo + gap), hi - gap) if hi - lo > 2 * gap else 0.5 * (lo + hi)
            else:
                c = _first_root(reports[prev], reports[lo], prev, lo) if prev is not None else math.nan
                if not math.isfinite(c) or c <= lo:
                    c = 2.0 * lo if lo > 0 else 1.0
                # overshoot a little so that the step most likely brackets the root
                c = min(max(c * (1.0 + 2.0 * tol), lo * (1.0 + tol)), max_scale)
        else:
            c = min(candidate, max_scale) if hi is None else min(max(candidate, lo), hi)
            candidate = None
            if c == lo or c == hi:
                continue
        if check(c).passed:
            prev, lo = lo, c
            side = "lo"
        else:
            hi = c
            side = "hi"
        stuck = stuck + 1 if side == last_side else 0
        last_side = side
    return done(lo)


def _advice(hexapod, t, P, report, datum_in_platform, payload, wrench, start_pose, table):
    """The largest amplitude scale (about the start pose, at most 1) and smallest time stretch that would pass."""
    failed = {r.name for r in report.failed}
    if not failed <= _SCALABLE or "start" in failed:
        return None, None
    start = np.zeros(6) if start_pose is None else _as_poses(start_pose)[0]
    kw = dict(datum_in_platform=datum_in_platform, payload=payload, external_wrench=wrench, start_pose=start_pose,
              clearance_table=table)
    found = search_scale(hexapod, t, P, kw, tol=1e-4, max_scale=1.0, center=start, known={1.0: report})
    scale = found.scale if found.scale > 0 else None

    def slower_passes(stretch):
        r = check_trajectory(hexapod, t * stretch, P, advise=False, **kw)
        # a slowed-down motion is resampled before it is sent: its sample rate is not the point here
        return all(res.passed for name, res in r.results.items() if name != "sample_rate")

    stretch = None
    if failed <= {"speed", "acceleration", "motor_speed", "thrust"} and "thrust" not in failed:
        lo_s, hi_s = 1.0, 64.0
        if slower_passes(hi_s):
            for _ in range(16):
                mid = 0.5 * (lo_s + hi_s)
                lo_s, hi_s = (lo_s, mid) if slower_passes(mid) else (mid, hi_s)
            stretch = hi_s
    return scale, stretch
