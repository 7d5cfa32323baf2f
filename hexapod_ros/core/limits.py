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
                                         angular_velocity, rotation_matrix)

__all__ = ["CONSTRAINTS", "ConstraintResult", "SafetyReport", "TrajectoryError", "check_trajectory",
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


def motion_arrays(datum: Datum, poses, pose_dot, pose_ddot, *, loads=(), external_wrench=None,
                  clearance_table=None, precondition=None):
    """Everything "Simulate Motions" computes for a block of poses, as arrays (paper, figure 4).

    Returns a dict: ``lengths``, ``speed``, ``acceleration``, ``force`` (N, 6); ``ab``, ``cd`` (N, 6, 2) joint
    angles; ``clearance`` (N, 12) yoke clearances (AB joints then CD joints; absent without a table).
    ``loads`` is a sequence of (mass, cg (3,) relative to the datum in datum axes, inertia (3, 3) at the cg).
    """
    P = poses
    R = rotation_matrix(P[:, 3:])
    r = np.matmul(R, datum.s.T).transpose(0, 2, 1)  # (N, 6, 3): joints relative to the datum
    legs = r + P[:, None, :3] - datum.b[None]
    L = np.sqrt(np.einsum("nij,nij->ni", legs, legs))
    lhat = legs / L[..., None]
    w = angular_velocity(P[:, 3:], pose_dot[:, 3:])
    al = angular_acceleration(P[:, 3:], pose_dot[:, 3:], pose_ddot[:, 3:])
    wxr = np.cross(w[:, None, :], r)
    q = pose_dot[:, None, :3] + wxr
    acc = pose_ddot[:, None, :3] + np.cross(al[:, None, :], r) + np.cross(w[:, None, :], wxr)
    ldot = np.einsum("nij,nij->ni", lhat, q)
    lddot = np.einsum("nij,nij->ni", lhat, acc) + (np.einsum("nij,nij->ni", q, q) - ldot ** 2) / L

    # U-joint angles (paper, "Joint Kinematics"): components of the actuator direction in each joint's frame.
    u_ab, n_ab = datum.ab_axis, datum.ab_normal
    w_ab = np.cross(n_ab, u_ab)
    ab = np.stack([np.arctan2(-np.einsum("nij,ij->ni", lhat, w_ab), lhat @ n_ab),
                   np.arcsin(np.clip(np.einsum("nij,ij->ni", lhat, u_ab), -1, 1))], axis=-1)
    # platform joints: the frame turns with the platform; express -lhat in platform (datum) axes instead.
    lp = -np.matmul(lhat, R)  # rows: R^T (-l_hat_i)
    u_cd, n_cd = datum.cd_axis, datum.cd_normal
    w_cd = np.cross(n_cd, u_cd)
    cd = np.stack([np.arctan2(-np.einsum("nij,ij->ni", lp, w_cd), lp @ n_cd),
                   np.arcsin(np.clip(np.einsum("nij,ij->ni", lp, u_cd), -1, 1))], axis=-1)

    # Eqs. 7-8: loads about the datum in the datum's home axes.
    g = datum.M.T @ np.array([0.0, 0.0, -GRAVITY])
    wrench = np.zeros((P.shape[0], 6))
    for mass, cg, inertia in loads:
        wrench += rigid_body_load(mass, cg, inertia, R, w, al, pose_ddot[:, :3], g)
    if external_wrench is not None:
        wrench += external_wrench
    force = solve_leg_forces(leg_force_matrix(lhat, r), wrench, precondition)

    out = dict(lengths=L, speed=ldot, acceleration=lddot, force=force, ab=ab, cd=cd)
    if clearance_table is not None:
        out["clearance"] = np.concatenate([clearance_table.lookup(ab[..., 0], ab[..., 1]),
                                           clearance_table.lookup(cd[..., 0], cd[..., 1])], axis=1)
    return out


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


def simulate_motions(datum: Datum, times, poses, *, payload=None, external_wrench=None, clearance_table=None):
    """All per-sample arrays of :func:`motion_arrays` for a whole (small) trajectory, for plots and tests."""
    P = _as_poses(poses)
    t = np.asarray(times, dtype=float)
    v, a = pose_derivatives(t, P)
    return motion_arrays(datum, P, v, a, loads=_loads(datum, payload), external_wrench=external_wrench,
                         clearance_table=clearance_table, precondition=_home_precondition(datum))


class _Worst:
    """Running worst value of one constraint across chunks."""

    def __init__(self, larger_is_worse: bool):
        self.sign = 1.0 if larger_is_worse else -1.0
        self.value = -math.inf
        self.index = None
        self.where = None
        self.violations = 0
        self.first = None

    def update(self, values: np.ndarray, offset: int, bad: np.ndarray | None):
        """``values`` (n, k): per sample and per actuator/joint; ``bad`` (n,) samples outside the limit."""
        s = self.sign * values
        flat = int(np.argmax(s))
        i, j = divmod(flat, values.shape[1])
        if s[i, j] > self.value:
            self.value, self.index, self.where = float(s[i, j]), offset + i, j
        if bad is not None and bad.any():
            self.violations += int(bad.sum())
            if self.first is None:
                self.first = offset + int(np.argmax(bad))

    @property
    def worst(self) -> float:
        return self.sign * self.value


def static_constraints(datum: Datum, poses, clearance_table=None) -> dict:
    """Per-pose booleans (N,) for the pose-only limits: ``stroke``, ``ujoint_base``, ``ujoint_platform`` and
    ``clearance`` (the last only with a table). Used for the range of motion (no speeds, no loads)."""
    P = _as_poses(poses)
    zeros = np.zeros_like(P)
    m = motion_arrays(datum, P, zeros, zeros, clearance_table=clearance_table)
    h = datum.hexapod
    out = {
        "stroke": ((m["lengths"] >= h.actuator.min_length) & (m["lengths"] <= h.actuator.max_length)).all(1),
        "ujoint_base": (np.abs(m["ab"]) <= h.ab_max_angle).all((1, 2)),
        "ujoint_platform": (np.abs(m["cd"]) <= h.cd_max_angle).all((1, 2)),
    }
    if "clearance" in m:
        out["clearance"] = (m["clearance"] >= h.min_clearance).all(1)
    return out


def check_trajectory(hexapod: Hexapod, times, poses, *, datum_in_platform=(0, 0, 0, 0, 0, 0),
                     payload: Payload | None = None, external_wrench=None, start_pose=None,
                     clearance_table=None, chunk: int = 16384, advise: bool = True) -> SafetyReport:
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
    results["sample_rate"] = ConstraintResult(
        "sample_rate", slow >= h.min_sample_rate, slow, h.min_sample_rate, slow - h.min_sample_rate, "Hz",
        index=int(np.argmax(dt)) + 1, time_s=float(t[int(np.argmax(dt))]),
        advice="" if slow >= h.min_sample_rate else f"resample at {h.min_sample_rate:g} Hz or faster")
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

    V, A = pose_derivatives(t, P)
    loads = _loads(datum, payload)
    pre = _home_precondition(datum)
    trackers = {
        "stroke_hi": _Worst(True), "stroke_lo": _Worst(False), "speed": _Worst(True), "acceleration": _Worst(True),
        "thrust": _Worst(True), "ujoint_base": _Worst(True), "ujoint_platform": _Worst(True),
        "clearance": _Worst(False), "continuity": _Worst(True), "motor_speed": _Worst(True),
    }
    prev_L = None
    rpm_per_mps = 60.0 / act.screw_lead
    speed_limit = act.max_speed
    for s0 in range(0, n, chunk):
        s1 = min(n, s0 + chunk)
        ew = None if external_wrench is None else external_wrench[s0:s1]
        m = motion_arrays(datum, P[s0:s1], V[s0:s1], A[s0:s1], loads=loads, external_wrench=ew,
                          clearance_table=clearance_table, precondition=pre)
        L = m["lengths"]
        trackers["stroke_hi"].update(L, s0, (L > act.max_length).any(1))
        trackers["stroke_lo"].update(L, s0, (L < act.min_length).any(1))
        sp = np.abs(m["speed"])
        trackers["speed"].update(sp, s0, (sp > speed_limit).any(1))
        rpm = sp * rpm_per_mps
        trackers["motor_speed"].update(rpm, s0, (rpm > act.max_motor_rpm).any(1))
        ac = np.abs(m["acceleration"])
        trackers["acceleration"].update(ac, s0, (ac > act.max_acceleration).any(1))
        f = np.abs(m["force"])
        trackers["thrust"].update(f, s0, (f > act.max_thrust).any(1))
        ab = np.abs(m["ab"]).reshape(s1 - s0, 12)
        trackers["ujoint_base"].update(ab, s0, (ab > h.ab_max_angle).any(1))
        cd = np.abs(m["cd"]).reshape(s1 - s0, 12)
        trackers["ujoint_platform"].update(cd, s0, (cd > h.cd_max_angle).any(1))
        if "clearance" in m:
            c = m["clearance"]
            trackers["clearance"].update(c, s0, (c < h.min_clearance).any(1))
        Lc = L if prev_L is None else np.concatenate([prev_L, L])
        step = np.abs(np.diff(Lc, axis=0))
        if step.size:
            trackers["continuity"].update(step, s0 + (1 if prev_L is None else 0),
                                          (step > h.max_step).any(1))
        prev_L = L[-1:]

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
    for name, limit, joint in (("ujoint_base", h.ab_max_angle, "AB"), ("ujoint_platform", h.cd_max_angle, "CD")):
        tr = trackers[name]
        i, ti, tf = at(tr)
        leg, axis = divmod(tr.where, 2)
        results[name] = ConstraintResult(name, tr.violations == 0, tr.worst, limit, limit - tr.worst, "rad", i, ti,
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
            hexapod, t, P, report, datum_in_platform, payload, external_wrench, start_pose, clearance_table, chunk)
    return report


def _finish(h, results, n, duration, scale, tscale) -> SafetyReport:
    passed = all(r.passed for r in results.values())
    return SafetyReport(passed, n, duration, results, scale, tscale, h.digest())


def _advice(hexapod, t, P, report, datum_in_platform, payload, wrench, start_pose, table, chunk):
    """The largest amplitude scale (about the start pose) and smallest time stretch that would pass."""
    failed = {r.name for r in report.failed}
    if not failed <= _SCALABLE or "start" in failed:
        return None, None
    start = np.zeros(6) if start_pose is None else _as_poses(start_pose)[0]

    def passes(scale=1.0, stretch=1.0):
        r = check_trajectory(hexapod, t * stretch, start + (P - start) * scale, datum_in_platform=datum_in_platform,
                             payload=payload, external_wrench=wrench, start_pose=start_pose,
                             clearance_table=table, chunk=chunk, advise=False)
        return r.passed

    lo, hi = 0.0, 1.0
    for _ in range(18):  # bisection to about 4e-6
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if passes(scale=mid) else (lo, mid)
    scale = lo if lo > 0 else None
    stretch = None
    if failed <= {"speed", "acceleration", "motor_speed", "thrust"} and "thrust" not in failed:
        lo_s, hi_s = 1.0, 64.0
        if passes(stretch=hi_s):
            for _ in range(16):
                mid = 0.5 * (lo_s + hi_s)
                lo_s, hi_s = (lo_s, mid) if passes(stretch=mid) else (mid, hi_s)
            stretch = hi_s
    return scale, stretch
