"""The whole-trajectory safety check (hexapod_ros/core/limits/), point-to-point moves (core/motion.py) and the
range of motion (core/workspace.py; paper, Table 2).

Every verdict is recomputed independently (conftest.py): lengths from the base-frame joint positions, actuator speed
and acceleration by finite differences of those lengths along the continuous trajectory, U-joint angles from
``ujoint_angles`` on the reference leg directions, leg forces from a hand-assembled eq. 8 solved with LAPACK, with the
loads from finite differences of the cg paths and angular momenta. Limits are read from the loaded Hexapod.
"""
from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hexapod_ros.core import kinematics as K
from hexapod_ros.core.dynamics import Payload
from hexapod_ros.io.hexapod_file import load_hexapod
from hexapod_ros.core.limits import (CONSTRAINTS, TrajectoryError, check_trajectory, simulate_motions,
                                     static_constraints)
from hexapod_ros.core.motion import minimum_jerk, plan_sequence
from hexapod_ros.core.workspace import range_of_motion

DEG = math.pi / 180.0
POSE_ONLY = {"stroke", "ujoint_base", "ujoint_platform", "clearance", "continuity", "sample_rate", "start", "time"}
#: relative closeness to a limit below which a finite-difference based verdict is not compared
FD_BAND = 0.02


# ---------------------------------------------------------------------------------- reference verdicts
@dataclasses.dataclass
class Metric:
    """Per-sample, per-element values of one constraint, with its limit; ``sense`` +1: larger is worse."""

    values: np.ndarray  # (N, k)
    limit: float
    sense: float
    labels: list
    offset: int = 0  # sample index of row 0

    @property
    def worst(self) -> float:
        return float(self.sense * (self.sense * self.values).max())

    @property
    def argworst(self):
        i, j = np.unravel_index(np.argmax(self.sense * self.values), self.values.shape)
        return int(i) + self.offset, int(j)

    @property
    def passed(self) -> bool:
        return bool((self.sense * (self.values - self.limit) <= 0).all())

    def near(self, band: float) -> bool:
        return abs(self.worst - self.limit) <= band * abs(self.limit)


def _joint_labels(kind):
    return [f"joint {kind}{i + 1} ({ax} axis)" for i in range(6) for ax in ("first", "second")]


def pose_metrics(ref, h, P, *, table=None, datum_t=(0.0, 0.0, 0.0)):
    """Independent values of the pose-only constraints (stroke, U-joint angles, clearance) at poses (N, 6)."""
    L = ref.lengths(h, P, datum_t)
    legs = ref.legs_in_base(h, P, datum_t)
    lhat = legs / np.linalg.norm(legs, axis=-1, keepdims=True)
    datum = K.Datum.of(h, list(datum_t) + [0, 0, 0])
    ab, cd = K.ujoint_angles(datum, lhat, ref.rot(P[:, 3:]))
    act = h.actuator
    legs_lbl = [f"actuator {i + 1}" for i in range(6)]
    out = {
        "stroke_hi": Metric(L, act.max_length, 1.0, legs_lbl),
        "stroke_lo": Metric(L, act.min_length, -1.0, legs_lbl),
        # per-axis limits [first, second]: the worst joint is the one nearest its own axis' limit (utilisation)
        "ujoint_base": Metric((np.abs(ab) / h.ab_max_angle).reshape(-1, 12), 1.0, 1.0, _joint_labels("AB")),
        "ujoint_platform": Metric((np.abs(cd) / h.cd_max_angle).reshape(-1, 12), 1.0, 1.0, _joint_labels("CD")),
        "continuity": Metric(np.abs(np.diff(L, axis=0)), h.max_step, 1.0, legs_lbl, offset=1),
    }
    if table is not None:
        c = np.concatenate([table.lookup(ab[..., 0], ab[..., 1]), table.lookup(cd[..., 0], cd[..., 1])], axis=1)
        out["clearance"] = Metric(c, h.min_clearance, -1.0, [f"yokes of joint AB{i + 1}" for i in range(6)]
                                  + [f"yokes of joint CD{i + 1}" for i in range(6)])
    return out


def reference_metrics(ref, h, traj, *, table=None, datum_t=(0.0, 0.0, 0.0), payload=None, wrench=None):
    """Independent per-constraint values of a continuous trajectory sampled at ``traj.times``."""
    t, P = traj.times, traj.poses()
    out = pose_metrics(ref, h, P, table=table, datum_t=datum_t)
    speed, acc = ref.length_rates(h, traj, datum_t)
    T_L, _ = ref.leg_force_system(h, P, datum_t)
    load = ref.rigid_loads(h, traj, ref.bodies_of(h, payload), datum_t)
    if wrench is not None:
        load = load + wrench
    F = np.linalg.solve(T_L, load[..., None])[..., 0]
    act = h.actuator
    legs_lbl = [f"actuator {i + 1}" for i in range(6)]
    out.update({
        "speed": Metric(np.abs(speed), act.max_speed, 1.0, legs_lbl),
        "motor_speed": Metric(np.abs(speed) * 60.0 / act.screw_lead, act.max_motor_rpm, 1.0,
                              [f"motor {i + 1}" for i in range(6)]),
        "acceleration": Metric(np.abs(acc), act.max_acceleration, 1.0, legs_lbl),
        "thrust": Metric(np.abs(F), act.max_thrust, 1.0, legs_lbl),
        "sample_rate": Metric(np.array([[1.0 / np.diff(t).max()]]), h.min_sample_rate, -1.0, [None]),
    })
    return out


def band_of(name):
    if name == "clearance":  # the check looks the table up at its padded angles
        return 1e-5
    return 1e-6 if name in POSE_ONLY else FD_BAND


def verdicts(metrics):
    """{constraint name: (passed, near the limit)} from reference metrics."""
    out = {}
    for name, m in metrics.items():
        if name.startswith("stroke"):
            continue
        out[name] = (m.passed, m.near(band_of(name)))
    hi, lo = metrics["stroke_hi"], metrics["stroke_lo"]
    out["stroke"] = (hi.passed and lo.passed, hi.near(1e-6) or lo.near(1e-6))
    return out


def assert_verdicts_agree(report, metrics):
    for name, (passed, near) in verdicts(metrics).items():
        if near:
            continue
        assert report.results[name].passed == passed, (name, report.results[name], metrics[name].worst
                                                       if name in metrics else None)
    assert report.passed == all(r.passed for r in report.results.values())


def stroke_metric(report, metrics):
    return metrics["stroke_lo"] if report.results["stroke"].limit == metrics["stroke_lo"].limit \
        else metrics["stroke_hi"]


def assert_failure_details(h, report, name, metrics, times):
    """A failing constraint: worst, limit, margin sign, where, and time of the worst sample, against the reference."""
    r = report.results[name]
    m = stroke_metric(report, metrics) if name == "stroke" else metrics[name]
    assert not m.passed and not r.passed
    rel = 1e-9 if name in POSE_ONLY else FD_BAND
    i, j = m.argworst
    if name.startswith("ujoint"):
        # reported: the angle of the joint axis nearest its limit, and that axis' limit; the check may pad the angles
        # by its arctangent series' error bound (~1e-8 rad), never by more
        lim = (h.ab_max_angle if name == "ujoint_base" else h.cd_max_angle)[j % 2]
        assert r.limit == pytest.approx(lim, rel=1e-15)
        assert r.worst == pytest.approx(m.worst * lim, abs=1e-7)
        assert r.margin == pytest.approx(r.limit - r.worst, rel=1e-12)
    else:
        assert r.limit == m.limit
        assert r.worst == pytest.approx(m.worst, rel=rel, abs=1e-8 if name == "clearance" else 1e-12)
        assert r.margin == pytest.approx(m.sense * (m.limit - r.worst), rel=1e-12, abs=1e-15)
    assert r.margin < 0
    assert r.violations > 0 and r.first_violation_s is not None
    if name in POSE_ONLY:  # exact: the same sample and element
        assert r.where == m.labels[j], (r.where, m.labels[j])
        assert r.index == i
    else:  # the reported sample and element are (within the FD error) the worst ones
        jj = m.labels.index(r.where)
        assert m.values[r.index - m.offset, jj] == pytest.approx(m.worst, rel=rel)
    assert r.time_s == pytest.approx(times[r.index], abs=1e-12)


def check(h, traj_or_t, poses=None, **kw):
    if poses is None:
        return check_trajectory(h, traj_or_t.times, traj_or_t.poses(), **kw)
    return check_trajectory(h, traj_or_t, poses, **kw)


def assert_amplitude_advice(h, report, times, poses, start=None, **kw):
    """max_amplitude_scale: scaled by it (about the start pose) the trajectory passes, by 1.02 x it fails."""
    s = report.max_amplitude_scale
    assert s is not None and 0 < s < 1
    start = np.zeros(6) if start is None else np.asarray(start, dtype=float)
    ok = check_trajectory(h, times, start + (poses - start) * s, start_pose=start, advise=False, **kw)
    assert ok.passed, ok.message()
    bad = check_trajectory(h, times, start + (poses - start) * s * 1.02, start_pose=start, advise=False, **kw)
    assert not bad.passed
    return s


def assert_time_advice(h, report, times, poses, **kw):
    s = report.min_time_scale
    assert s is not None and s > 1
    assert check_trajectory(h, times * s, poses, advise=False, **kw).passed
    assert not check_trajectory(h, times * s / 1.02, poses, advise=False, **kw).passed
    return s


# ------------------------------------------------------------------------------- property: agreement
SCALE = np.array([0.35, 0.35, 0.3, 35 * DEG, 35 * DEG, 50 * DEG])


@st.composite
def trajectories(draw, ref):
    rate = draw(st.sampled_from([60.0, 125.0, 200.0, 250.0, 400.0]))
    family = draw(st.sampled_from(["move", "bump", "multisine"]))
    active = np.array(draw(st.lists(st.booleans(), min_size=6, max_size=6)))
    frac = np.array(draw(st.lists(st.floats(-1, 1), min_size=6, max_size=6)))
    size = draw(st.floats(0.0, 1.2))
    A = size * frac * SCALE * active
    if family == "move":
        T = draw(st.floats(max(0.15, 50 / rate), 2.0))
        hold = draw(st.sampled_from([0.0, 0.2]))
        traj = ref.move(A, T, rate, hold, law=ref.s7)
    elif family == "bump":
        T = draw(st.floats(max(0.3, 100 / rate), 2.5))
        traj = ref.bump(A, T, rate, law=ref.s7)
    else:
        ramp_min = max(0.2, 50 / rate)
        T = draw(st.floats(max(1.0, 3 * ramp_min), 3.0))
        fmax = min(2.5, rate / 50.0)
        freqs = np.array(draw(st.lists(st.floats(0.2, fmax), min_size=2, max_size=2)))
        weights = np.array(draw(st.lists(st.floats(0, 1), min_size=6, max_size=6)))
        phases = np.array(draw(st.lists(st.floats(0, 2 * math.pi), min_size=12, max_size=12))).reshape(2, 6)
        amps = np.stack([A * weights, A * (1 - weights)])
        ramp = draw(st.floats(ramp_min, T / 3))
        traj = ref.multisine(amps, freqs, phases, T, rate, ramp)
    payload = None
    if draw(st.booleans()):
        payload = Payload(draw(st.floats(0.0, 1500.0)), (0.0, draw(st.floats(-0.05, 0.05)), draw(st.floats(-0.5, 0))),
                          np.diag([draw(st.floats(0, 30)), draw(st.floats(0, 30)), draw(st.floats(0, 30))]))
    datum_t = (0.0, 0.0, draw(st.sampled_from([0.0, -0.375])))
    return traj, payload, datum_t


@settings(max_examples=150, deadline=None)
@given(st.data())
def test_verdicts_agree_with_reference(hexapod, table, ref, data):
    traj, payload, datum_t = data.draw(trajectories(ref))
    report = check(hexapod, traj, payload=payload, datum_in_platform=list(datum_t) + [0, 0, 0],
                   clearance_table=table, advise=False)
    metrics = reference_metrics(ref, hexapod, traj, table=table, datum_t=datum_t, payload=payload)
    assert set(report.results) == set(CONSTRAINTS)
    assert report.results["time"].passed and report.results["start"].passed
    assert_verdicts_agree(report, metrics)
    if report.passed:  # every accepted trajectory satisfies every limit (within the finite-difference error)
        for name, m in metrics.items():
            tol = 1e-9 if name.split("_")[0] in POSE_ONLY or name in POSE_ONLY else FD_BAND
            assert m.sense * (m.worst - m.limit) <= tol * abs(m.limit), name


@settings(max_examples=40, deadline=None)
@given(st.data())
def test_verdicts_with_external_wrench(hexapod, ref, data):
    """A constant external (hydrodynamic) wrench about the datum adds to the loads of eq. 8."""
    traj, payload, datum_t = data.draw(trajectories(ref))
    w = np.array(data.draw(st.lists(st.floats(-1, 1), min_size=6, max_size=6))) * [3000, 3000, 8000, 800, 800, 600]
    W = np.tile(w, (traj.times.size, 1))
    report = check(hexapod, traj, payload=payload, datum_in_platform=list(datum_t) + [0, 0, 0], external_wrench=W,
                   advise=False)
    metrics = reference_metrics(ref, hexapod, traj, datum_t=datum_t, payload=payload, wrench=W)
    passed, near = verdicts(metrics)["thrust"]
    if not near:
        assert report.results["thrust"].passed == passed


def test_simulate_motions_joint_angles_are_ujoint_angles(hexapod, ref):
    """motion_arrays computes the U-joint angles itself: they must be those of kinematics.ujoint_angles."""
    rng = np.random.default_rng(8)
    P = rng.uniform(-1, 1, (200, 6)) * [0.2, 0.2, 0.15, 0.3, 0.3, 0.6]
    for datum_in_platform in ([0, 0, 0, 0, 0, 0], [0.01, 0.02, -0.375, 0, 0, 0]):
        datum = K.Datum.of(hexapod, datum_in_platform)
        out = simulate_motions(datum, np.arange(200) * 1e-3, P)
        L, lhat, R = K.inverse_kinematics(datum, P, return_vectors=True)
        ab, cd = K.ujoint_angles(datum, lhat, R)
        np.testing.assert_allclose(out["ab"], ab, atol=1e-12)
        np.testing.assert_allclose(out["cd"], cd, atol=1e-12)
        np.testing.assert_allclose(out["lengths"], ref.lengths(hexapod, P, datum_in_platform[:3]), atol=1e-13)


def test_static_constraints(hexapod, ref, table):
    rng = np.random.default_rng(9)
    P = rng.uniform(-1, 1, (500, 6)) * [0.45, 0.45, 0.35, 0.4, 0.4, 1.3]
    ok = static_constraints(K.Datum.of(hexapod), P, table)
    m = pose_metrics(ref, hexapod, P, table=table)
    act = hexapod.actuator
    np.testing.assert_array_equal(ok["stroke"], ((m["stroke_hi"].values <= act.max_length)
                                                 & (m["stroke_lo"].values >= act.min_length)).all(1))
    for name in ("ujoint_base", "ujoint_platform", "clearance"):
        expected = (m[name].sense * (m[name].values - m[name].limit) <= 0).all(1)
        near = np.abs(m[name].values - m[name].limit).min(1) < 1e-6 * abs(m[name].limit)
        np.testing.assert_array_equal(ok[name][~near], expected[~near], err_msg=name)
    assert 0 < ok["stroke"].mean() < 1 and 0 < ok["ujoint_platform"].mean() < 1  # both verdicts occur


# ------------------------------------------------------------------------- targeted: one per constraint
def _home_leg(h):
    legs = h.platform_joints + [0, 0, h.platform_home_z] - h.base_joints
    return np.hypot(legs[:, 0], legs[:, 1]), legs[:, 2]  # horizontal reach, vertical (negative: hanging)


def _dz_for_length(h, length):
    """z move (all legs alike) that makes the legs ``length`` long, by hand: sqrt(d^2 + (hz + dz)^2) = length."""
    d, hz = _home_leg(h)
    return float(-math.sqrt(length ** 2 - d[0] ** 2) - hz[0])


@pytest.mark.parametrize("side", ["lo", "hi"])
def test_stroke_too_far_in_z(hexapod, ref, side):
    act = hexapod.actuator
    target = act.min_length - 0.01 if side == "lo" else act.max_length + 0.01
    dz = _dz_for_length(hexapod, target)
    assert (dz > 0) == (side == "lo")  # shorter legs: the platform rises towards the base
    traj = ref.bump([0.004, 0.002, dz, 0, 0, 0], 3.0, 200.0)  # slow: only the stroke fails
    report = check(hexapod, traj)
    m = reference_metrics(ref, hexapod, traj)
    assert_verdicts_agree(report, m)
    assert [r.name for r in report.failed] == ["stroke"]
    assert_failure_details(hexapod, report, "stroke", m, traj.times)
    r = report.results["stroke"]
    assert r.limit == (act.min_length if side == "lo" else act.max_length)
    assert r.time_s == pytest.approx(1.5)  # the peak of the bump
    assert r.worst == pytest.approx(target, abs=5e-3)
    assert_amplitude_advice(hexapod, report, traj.times, traj.poses())
    assert report.min_time_scale is None  # no timing fixes a pose limit
    assert "stroke" in report.message() and "FAIL" in report.table()


def _timed_move(ref, h, A, metric, target, rate=1000.0, power=1, start=None):
    """A minimum-jerk move from ``start`` to A (then 0.1 s at rest) whose duration puts ``metric`` at ``target``:
    along the same path, speeds go as 1 / T and accelerations as 1 / T^2."""
    probe = reference_metrics(ref, h, ref.move(A, 1.0, rate, 0.1, start=start))
    T = (probe[metric].worst / target) ** (1.0 / power)
    return ref.move(A, T, rate, 0.1, start=start), probe, T


def test_speed(hexapod, ref):
    act = hexapod.actuator
    # a long z move from near the bottom of the stroke to near its top, starting there (not at home): fast enough for
    # the speed limit, not for the acceleration limit
    start = np.array([0.0, 0.0, 0.9 * _dz_for_length(hexapod, act.max_length), 0, 0, 0])
    A = np.array([0.01, 0.005, 0.9 * _dz_for_length(hexapod, act.min_length), 0, 0, 0])
    traj, probe, T = _timed_move(ref, hexapod, A, "speed", 1.15 * act.max_speed, start=start)
    assert probe["acceleration"].worst / T ** 2 < 0.85 * act.max_acceleration  # only the speed fails
    report = check(hexapod, traj, start_pose=start)
    m = reference_metrics(ref, hexapod, traj)
    assert_verdicts_agree(report, m)
    assert {r.name for r in report.failed} in ({"speed"}, {"speed", "motor_speed"})
    assert_failure_details(hexapod, report, "speed", m, traj.times)
    assert report.results["speed"].worst == pytest.approx(1.15 * act.max_speed, rel=0.01)
    assert_amplitude_advice(hexapod, report, traj.times, traj.poses(), start=start)


def test_acceleration(hexapod, ref):
    act = hexapod.actuator
    A = np.array([0.004, 0.002, 0.01, 0, 0, 0])
    traj, probe, T = _timed_move(ref, hexapod, A, "acceleration", 1.5 * act.max_acceleration, power=2)
    assert probe["speed"].worst / T < 0.8 * act.max_speed
    report = check(hexapod, traj)
    m = reference_metrics(ref, hexapod, traj)
    assert_verdicts_agree(report, m)
    assert [r.name for r in report.failed] == ["acceleration"]
    assert_failure_details(hexapod, report, "acceleration", m, traj.times)
    assert report.results["acceleration"].worst == pytest.approx(1.5 * act.max_acceleration, rel=0.02)
    assert_amplitude_advice(hexapod, report, traj.times, traj.poses())


def test_time_advice(hexapod, ref):
    """min_time_scale: slowed down by it the trajectory passes, by 2 % less it fails. Sampled at 10 kHz, so that
    the stretched trajectory keeps a sample rate above the minimum (see the next test)."""
    act = hexapod.actuator
    traj, _, _ = _timed_move(ref, hexapod, np.array([0.004, 0.002, 0.01, 0, 0, 0]), "acceleration",
                             1.5 * act.max_acceleration, rate=10000.0, power=2)
    report = check(hexapod, traj)
    assert [r.name for r in report.failed] == ["acceleration"]
    s = assert_time_advice(hexapod, report, traj.times, traj.poses())
    assert s == pytest.approx(math.sqrt(1.5), rel=0.03)  # accelerations go as 1 / T^2
    assert "slow the motion down by a factor of" in report.message()


def test_time_advice_at_1_khz(hexapod, ref):
    act = hexapod.actuator
    traj, _, _ = _timed_move(ref, hexapod, np.array([0.004, 0.002, 0.01, 0, 0, 0]), "acceleration",
                             1.5 * act.max_acceleration, rate=1000.0, power=2)
    report = check(hexapod, traj)
    assert [r.name for r in report.failed] == ["acceleration"]
    assert check_trajectory(hexapod, traj.times * 1.5, traj.poses()).passed  # slowing down does help
    assert_time_advice(hexapod, report, traj.times, traj.poses())


def test_motor_speed_with_a_fine_screw(hexapod, ref, variant):
    """A screw lead with which the motor's rpm limit is half the actuator's rated speed: the motor binds first."""
    act = hexapod.actuator
    lead = 0.5 * act.max_speed * 60.0 / act.max_motor_rpm
    h = load_hexapod(variant({"actuator.screw_lead": lead}))
    assert h.actuator.screw_lead == lead
    A = np.array([0.02, 0.0, 0.5 * _dz_for_length(h, act.max_length), 0, 0, 0])
    traj, probe, T = _timed_move(ref, h, A, "speed", 0.75 * act.max_speed)  # 1.5 x the motor's, 0.75 x the actuator's
    assert probe["acceleration"].worst / T ** 2 < 0.85 * act.max_acceleration
    report = check(h, traj)
    m = reference_metrics(ref, h, traj)
    assert_verdicts_agree(report, m)
    assert [r.name for r in report.failed] == ["motor_speed"]
    assert_failure_details(h, report, "motor_speed", m, traj.times)
    r = report.results["motor_speed"]
    assert r.limit == act.max_motor_rpm and r.where.startswith("motor ")
    assert r.worst == pytest.approx(1.5 * act.max_motor_rpm, rel=0.01)
    assert report.results["speed"].passed
    assert report.results["speed"].worst == pytest.approx(0.75 * act.max_speed, rel=0.01)
    assert_amplitude_advice(h, report, traj.times, traj.poses())


def _static_home_force(h, total_mass):
    d, hz = _home_leg(h)
    return total_mass * 9.80665 / (6 * np.abs(hz[0]) / math.hypot(d[0], hz[0]))


def test_thrust_from_inertia(hexapod, ref):
    """A payload that loads the legs to 80 % of the thrust limit at rest; a vertical bump's inertia adds the rest."""
    act = hexapod.actuator
    m_total = 0.8 * act.max_thrust / _static_home_force(hexapod, 1.0)
    payload = Payload(m_total - hexapod.platform_mass, (0.0, 0.0, -0.375), np.diag([5.0, 5.0, 2.0]))
    A = np.array([0.01, 0.0, -0.05, 0, 0, 0])
    T = 0.5  # peak vertical acceleration of the bump ~ 4 * 5.77 * 0.05 / 0.5^2 = 4.6 m/s^2
    traj = ref.bump(A, T, 1000.0, law=ref.s7)
    report = check(hexapod, traj, payload=payload)
    m = reference_metrics(ref, hexapod, traj, payload=payload)
    assert_verdicts_agree(report, m)
    assert [r.name for r in report.failed] == ["thrust"]
    assert_failure_details(hexapod, report, "thrust", m, traj.times)
    assert 1.05 * act.max_thrust < report.results["thrust"].worst < 1.5 * act.max_thrust
    assert_amplitude_advice(hexapod, report, traj.times, traj.poses(), payload=payload)


def test_thrust_huge_payload_at_rest(hexapod, ref):
    act = hexapod.actuator
    m_total = 3.0 * act.max_thrust / _static_home_force(hexapod, 1.0)
    payload = Payload(m_total - hexapod.platform_mass, (0.0, 0.0, -0.2), np.zeros((3, 3)))
    t = np.arange(21) / 200.0
    report = check_trajectory(hexapod, t, np.zeros((21, 6)), payload=payload)
    r = report.results["thrust"]
    assert not r.passed and [x.name for x in report.failed] == ["thrust"]
    assert r.worst == pytest.approx(3.0 * act.max_thrust, rel=1e-9)
    assert r.margin == pytest.approx(-2.0 * act.max_thrust, rel=1e-9)
    assert r.violations == 21 and r.first_violation_s == 0.0
    # nothing that scales the motion or slows it down can help
    assert report.max_amplitude_scale is None and report.min_time_scale is None


def _roll_boundary(ref, h, key):
    """Smallest roll at which the reference angles of the base ('ab') or platform ('cd') joints exceed the limit."""
    rolls = np.linspace(0, 80 * DEG, 4001)
    P = np.zeros((rolls.size, 6))
    P[:, 3] = rolls
    legs = ref.legs_in_base(h, P)
    lhat = legs / np.linalg.norm(legs, axis=-1, keepdims=True)
    ab, cd = K.ujoint_angles(K.Datum.of(h), lhat, ref.rot(P[:, 3:]))
    ang, lim = (ab, h.ab_max_angle) if key == "ab" else (cd, h.cd_max_angle)
    over = (np.abs(ang) > lim).any(axis=(1, 2))  # (N, 6, 2) against the per-axis limits (2,)
    assert over.any(), f"no roll up to 80 deg exceeds the {key} limit"
    return float(rolls[np.argmax(over)]), np.abs(ab).max(), np.abs(cd).max()


@pytest.mark.parametrize("name", ["ujoint_platform", "ujoint_base"])
def test_ujoint_large_roll(hexapod, ref, variant, name):
    h = hexapod
    if name == "ujoint_base":  # the base joints are not the first to bind in roll: tighten them in a copy
        legs = h.platform_joints + [0, 0, h.platform_home_z] - h.base_joints
        lhat = legs / np.linalg.norm(legs, axis=1, keepdims=True)
        ab0, _ = K.ujoint_angles(K.Datum.of(h), lhat[None], np.eye(3)[None])
        home = np.degrees(np.abs(ab0[0]).max(axis=0))  # largest home angle about each axis
        h = load_hexapod(variant({"ujoint.base_max_angle_deg": [float(home[0]) + 1.0, float(home[1]) + 1.0],
                                  "ujoint.platform_max_angle_deg": [89.0, 89.0]}))
    roll = _roll_boundary(ref, h, "ab" if name == "ujoint_base" else "cd")[0]
    traj = ref.bump([0, 0, 0, 1.1 * roll, 0, 0], 3.0, 200.0)
    report = check(h, traj)
    m = reference_metrics(ref, h, traj)
    assert_verdicts_agree(report, m)
    assert name in {r.name for r in report.failed}
    assert_failure_details(h, report, name, m, traj.times)
    r = report.results[name]
    kind = "AB" if name == "ujoint_base" else "CD"
    assert r.where.startswith(f"joint {kind}") and r.where.endswith("axis)")
    assert r.limit in list(h.ab_max_angle if name == "ujoint_base" else h.cd_max_angle)
    assert r.time_s == pytest.approx(1.5)
    s = assert_amplitude_advice(h, report, traj.times, traj.poses())
    if [x.name for x in report.failed] == [name]:
        assert s == pytest.approx(1 / 1.1, rel=0.01)  # the boundary was found to 0.02 deg


def test_clearance_binds(hexapod, ref, table, variant):
    """min_clearance between the home clearance and the smallest one along a roll bump: clearance fails there."""
    roll = 0.8 * _roll_boundary(ref, hexapod, "cd")[0]
    traj = ref.bump([0, 0, 0, roll, 0, 0], 3.0, 200.0)
    c = reference_metrics(ref, hexapod, traj, table=table)["clearance"].values
    c_home, c_min = c[0].min(), c.min()
    assert c_min < c_home - 2e-4, "the roll bump does not bring the yokes closer"
    h = load_hexapod(variant({"clearance.min_clearance": float(0.5 * (c_home + c_min))}))
    report = check(h, traj, clearance_table=table)
    m = reference_metrics(ref, h, traj, table=table)
    assert_verdicts_agree(report, m)
    assert [r.name for r in report.failed] == ["clearance"]
    assert_failure_details(h, report, "clearance", m, traj.times)
    assert report.results["clearance"].where.startswith("yokes of joint ")
    assert_amplitude_advice(h, report, traj.times, traj.poses(), clearance_table=table)
    # without a table there is no clearance check at all
    assert "clearance" not in check(h, traj).results


def test_clearance_impossible(hexapod, table, variant):
    h = load_hexapod(variant({"clearance.min_clearance": 1.0}))
    t = np.arange(11) / 200.0
    report = check_trajectory(h, t, np.zeros((11, 6)), clearance_table=table)
    r = report.results["clearance"]
    assert not r.passed and r.limit == 1.0 and r.margin < -0.9 and r.violations == 11
    assert report.max_amplitude_scale is None


def test_continuity_jump(hexapod, ref):
    n, k = 400, 200
    t = np.arange(n) / 1000.0
    P = np.zeros((n, 6))
    P[k:, :3] = [0.05, 0.013, 0.004]  # a 5 cm step between samples k-1 and k
    report = check_trajectory(hexapod, t, P)
    L = ref.lengths(hexapod, P)
    step = np.abs(np.diff(L, axis=0))
    assert step.max() > hexapod.max_step
    r = report.results["continuity"]
    assert not r.passed
    assert r.index == k and r.time_s == pytest.approx(t[k])
    assert r.where == f"actuator {int(np.argmax(step[k - 1])) + 1}"
    assert r.worst == pytest.approx(step.max(), rel=1e-12)
    assert r.margin == pytest.approx(hexapod.max_step - step.max(), rel=1e-12)
    assert r.violations == 1
    assert {"speed", "acceleration"} <= {x.name for x in report.failed}
    assert_amplitude_advice(hexapod, report, t, P)


def test_time_non_monotonic(hexapod):
    t = np.arange(50) / 200.0
    t[30] = t[28]  # goes back in time
    report = check_trajectory(hexapod, t, np.zeros((50, 6)))
    r = report.results["time"]
    assert not report.passed and not r.passed
    assert r.index == 30 and r.time_s == t[30]
    assert r.worst == pytest.approx(t[30] - t[29]) and r.worst < 0 and r.margin < 0
    assert r.violations == 1 and r.first_violation_s == t[30]
    assert set(report.results) == {"time", "sample_rate"}  # nothing else can be computed on such a time base
    assert report.max_amplitude_scale is None and report.min_time_scale is None
    t[30] = t[29]  # a repeated time is not increasing either
    assert not check_trajectory(hexapod, t, np.zeros((50, 6))).results["time"].passed


def test_sample_rate_10_hz(hexapod, ref):
    traj = ref.move([0.01, 0, 0, 0, 0, 0], 5.0, 10.0)
    report = check(hexapod, traj)
    r = report.results["sample_rate"]
    assert not r.passed and not report.passed
    assert r.worst == pytest.approx(10.0) and r.limit == hexapod.min_sample_rate
    assert r.margin == pytest.approx(10.0 - hexapod.min_sample_rate)
    assert f"{hexapod.min_sample_rate:g} Hz" in r.advice
    assert report.max_amplitude_scale is None
    # one slow gap is enough, and it is found
    t = np.arange(300) / 1000.0
    t[150:] += 0.1
    r = check_trajectory(hexapod, t, np.zeros((300, 6))).results["sample_rate"]
    assert not r.passed and r.worst == pytest.approx(1 / 0.101) and r.index == 150


def test_sample_rate_fast_enough(hexapod):
    rate = 1.5 * hexapod.min_sample_rate
    t = np.arange(40) / rate
    assert check_trajectory(hexapod, t, np.zeros((40, 6))).passed


def test_sample_rate_exactly_the_minimum(hexapod):
    rate = hexapod.min_sample_rate
    t = np.arange(101) / rate
    report = check_trajectory(hexapod, t, np.zeros((101, 6)))
    assert report.results["sample_rate"].passed, report.results["sample_rate"]


def test_start_not_at_start_pose(hexapod, ref):
    traj = ref.move([0.05, 0, 0, 0, 0, 0], 1.0, 200.0)
    P = traj.poses() + [0, 0, 0, 0, 0.004, 0]  # 0.004 rad of pitch at the first sample
    report = check_trajectory(hexapod, traj.times, P)
    r = report.results["start"]
    assert not r.passed and r.where == "pitch" and r.index == 0 and r.time_s == 0.0
    assert r.worst == pytest.approx(0.004) and r.limit == hexapod.start_tolerance and r.margin < 0
    assert report.max_amplitude_scale is None and report.min_time_scale is None
    # the same trajectory from a start pose that matches passes the start check
    report = check_trajectory(hexapod, traj.times, P, start_pose=P[0])
    assert report.results["start"].passed and report.passed


def test_not_starting_at_rest_is_caught_by_acceleration(hexapod, ref):
    """z(t) = A sin(pi t / (2 T)): moving at the first sample, at rest at the last one."""
    T, rate = 1.0, 1000.0
    t = np.arange(int(T * rate) + 1) / rate
    A = 0.02
    P = np.zeros((t.size, 6))
    P[:, 2] = A * np.sin(0.5 * np.pi * t / T)
    v0 = A * 0.5 * np.pi / T
    assert v0 < 0.5 * hexapod.actuator.max_speed
    report = check_trajectory(hexapod, t, P)
    assert [r.name for r in report.failed] == ["acceleration"]
    r = report.results["acceleration"]
    assert r.index in (0, 1) and r.worst > hexapod.actuator.max_acceleration
    assert r.time_s == pytest.approx(t[r.index])
    # the same path with a minimum-jerk start instead passes: it is the start, not the path
    P2 = P.copy()
    P2[:, 2] = A * ref.mj(t / T)
    assert check_trajectory(hexapod, t, P2, advise=False).passed


def test_bad_trajectory_input(hexapod):
    t = np.arange(10) / 200.0
    with pytest.raises(TrajectoryError, match="at least 2 samples"):
        check_trajectory(hexapod, t[:1], np.zeros((1, 6)))
    with pytest.raises(TrajectoryError, match=r"times: expected shape \(10,\)"):
        check_trajectory(hexapod, t[:9], np.zeros((10, 6)))
    with pytest.raises(TrajectoryError, match="not finite"):
        check_trajectory(hexapod, np.where(t > 0.02, np.nan, t), np.zeros((10, 6)))
    with pytest.raises(TrajectoryError, match="non-finite yaw"):
        check_trajectory(hexapod, t, np.where(np.arange(60).reshape(10, 6) == 53, np.inf, 0.0))
    with pytest.raises(TrajectoryError, match=r"expected shape \(N, 6\)"):
        check_trajectory(hexapod, t, np.zeros((10, 5)))
    with pytest.raises(TrajectoryError, match="external_wrench"):
        check_trajectory(hexapod, t, np.zeros((10, 6)), external_wrench=np.zeros((9, 6)))


def test_report_outputs(hexapod, ref):
    traj = ref.bump([0, 0, 0, 1.5 * _roll_boundary(ref, hexapod, "cd")[0], 0, 0], 3.0, 200.0)
    report = check(hexapod, traj)
    d = json.loads(report.to_json())
    assert d["passed"] is False and d["n_samples"] == traj.times.size
    assert d["results"]["ujoint_platform"]["passed"] is False
    assert d["max_amplitude_scale"] == pytest.approx(report.max_amplitude_scale)
    assert d["limits_digest"] == hexapod.digest() and len(hexapod.digest()) == 64
    msg = report.message()
    assert msg.startswith("REFUSED") and "ujoint_platform" in msg and "scale the amplitude by at most" in msg
    table = report.table()
    assert any(line.startswith("ujoint_platform") and "FAIL" in line for line in table.splitlines())
    assert any(line.startswith("time") and "pass" in line for line in table.splitlines())
    ok = check(hexapod, ref.bump([0.01, 0, 0, 0, 0, 0], 2.0, 200.0))
    assert ok.passed and ok.message().startswith("safe") and not ok.failed
    assert ok.max_amplitude_scale is None and ok.min_time_scale is None


# ------------------------------------------------------------------------------------------- motion
def test_minimum_jerk_boundary_values():
    assert minimum_jerk(0.0) == 0.0 and minimum_jerk(1.0) == 1.0
    assert minimum_jerk(0.5) == pytest.approx(0.5, abs=1e-15)
    assert minimum_jerk(0.25) == pytest.approx(0.25 ** 3 * (10 - 15 * 0.25 + 6 * 0.25 ** 2), abs=1e-15)
    np.testing.assert_array_equal(minimum_jerk([-1.0, 2.0]), [0.0, 1.0])  # clipped outside [0, 1]
    h = 1e-5
    for end in (0.0, 1.0):  # one-sided differences into the interval: zero slope and curvature
        d = 1 if end == 0.0 else -1
        s0, s1, s2 = (float(minimum_jerk(end + d * k * h)) for k in range(3))
        assert abs((s1 - s0) / h) < 1e-8
        assert abs((s2 - 2 * s1 + s0) / h ** 2) < 1e-3  # (the peak curvature is 5.77)
    # monotone, and symmetric: s(1 - tau) = 1 - s(tau)
    tau = np.linspace(0, 1, 1001)
    assert (np.diff(minimum_jerk(tau)) >= 0).all()
    np.testing.assert_allclose(minimum_jerk(1 - tau), 1 - minimum_jerk(tau), atol=1e-14)
    # peak slope 1.875 at the middle, peak curvature 10 / sqrt(3) (the planner's first guess uses both)
    s = minimum_jerk(tau)
    assert np.gradient(s, tau).max() == pytest.approx(1.875, rel=1e-4)
    assert np.gradient(np.gradient(s, tau), tau).max() == pytest.approx(10 / math.sqrt(3), rel=1e-3)


def test_plan_sequence_safe(hexapod, table):
    W = np.array([[0.05, 0, 0, 0, 0, 0], [0, 0.03, -0.04, 0, 0, 5 * DEG], [0, 0, 0, 3 * DEG, -2 * DEG, 0]])
    t, P, report = plan_sequence(hexapod, W, sample_rate=500.0, clearance_table=table)
    assert report.passed, report.message()
    np.testing.assert_allclose(P[-1], W[-1], atol=1e-12)
    np.testing.assert_allclose(P[0], 0.0, atol=0)
    for w in W:  # every waypoint is visited
        assert np.abs(P - w).max(axis=1).min() < 1e-12
    dt = np.diff(t)
    np.testing.assert_allclose(dt, 1 / 500.0, rtol=1e-6)
    # the plan passes an independent re-check
    assert check_trajectory(hexapod, t, P, clearance_table=table).passed


def test_plan_sequence_beyond_stroke(hexapod):
    dz = _dz_for_length(hexapod, hexapod.actuator.min_length - 0.02)
    t, P, report = plan_sequence(hexapod, [[0.02, 0, 0, 0, 0, 0], [0, 0, dz, 0, 0, 0]], sample_rate=500.0)
    assert not report.passed
    assert "stroke" in {r.name for r in report.failed}
    assert "stroke" in report.message()


def test_plan_sequence_shortest_duration(hexapod):
    target = np.array([0.0, 0.0, 0.5 * _dz_for_length(hexapod, hexapod.actuator.max_length), 0, 0, 0])
    t, P, report = plan_sequence(hexapod, [target], sample_rate=1000.0, duration=0.0)
    assert report.passed, report.message()
    T = t[-1]
    t2, P2, fast = plan_sequence(hexapod, [target], sample_rate=1000.0, duration=0.8 * T)
    assert not fast.passed
    failed = {r.name for r in fast.failed}
    assert failed & {"speed", "acceleration"} and failed <= {"speed", "acceleration", "motor_speed"}
    assert t2[-1] == pytest.approx(0.8 * T, abs=2e-3)
    # a fixed duration equal to the chosen one passes too
    assert plan_sequence(hexapod, [target], sample_rate=1000.0, duration=T)[2].passed


def test_plan_sequence_bad_input(hexapod):
    with pytest.raises(ValueError, match="sample_rate"):
        plan_sequence(hexapod, [[0.01, 0, 0, 0, 0, 0]], sample_rate=0.0)
    with pytest.raises(K.KinematicsError, match="waypoints"):
        plan_sequence(hexapod, [[0.01, 0, 0, 0, 0]])
    t, P, report = plan_sequence(hexapod, [[0, 0, 0, 0, 0, 0]])  # already there
    assert report.passed and t.size == 2 and np.all(P == 0)


# ---------------------------------------------------------------------------------------- workspace
TABLE2 = {  # paper, Table 2: (max, min, limited by) in m and degrees
    "x": (0.35, -0.34, "actuator"), "y": (0.33, -0.33, "actuator"), "z": (0.28, -0.25, "actuator"),
    "roll": (33.0, -33.0, "ujoint"), "pitch": (22.0, -34.0, "ujoint"), "yaw": (48.0, -48.0, "actuator"),
}


# Two ranges the shipped geometry cannot bring within 10 % (README, "Range of motion against the paper's Table 2"):
# with six identical U-joints whose limit shrinks as either angle grows, Ry = +22 deg cannot bind while
# Rx = +/-33 deg is free. The shipped values balance the two errors; the bound here is what they reach.
KNOWN_DEVIATIONS = {("roll", "max"): 0.125, ("roll", "min"): 0.125, ("pitch", "max"): 0.125}


def test_range_of_motion_reproduces_table_2(hexapod, table):
    rom = range_of_motion(hexapod, clearance_table=table)
    for dof, (mx, mn, by) in TABLE2.items():
        conv = 1.0 if dof in ("x", "y", "z") else 1.0 / DEG
        for key, paper in (("max", mx), ("min", mn)):
            rel = KNOWN_DEVIATIONS.get((dof, key), 0.10)
            assert rom[dof][key] * conv == pytest.approx(paper, rel=rel), (dof, key, rom[dof][key] * conv)
        assert rom[dof]["max_limited_by"] == by and rom[dof]["min_limited_by"] == by, (dof, rom[dof])
    assert sum(rel > 0.10 for rel in KNOWN_DEVIATIONS.values()) == 3  # nothing else may drift past 10 %


def test_range_of_motion_is_the_reference_boundary(hexapod, ref, table):
    """Whatever the tuning, each boundary is where the reference constraints first fail along that DOF."""
    rom = range_of_motion(hexapod, clearance_table=table)
    datum = K.Datum.of(hexapod)
    names = {"actuator": ("stroke",), "ujoint": ("ujoint_base", "ujoint_platform"), "clearance": ("clearance",)}
    for k, dof in enumerate(("x", "y", "z", "roll", "pitch", "yaw")):
        for key in ("max", "min"):
            v = rom[dof][key]
            assert (v > 0) == (key == "max")
            inside, outside = np.zeros((1, 6)), np.zeros((1, 6))
            inside[0, k], outside[0, k] = v * (1 - 1e-4), v * (1 + 1e-4) + (1e-5 if v > 0 else -1e-5)
            ok_in = static_constraints(datum, inside, table)
            ok_out = static_constraints(datum, outside, table)
            assert all(bool(a[0]) for a in ok_in.values()), (dof, key)
            failed = [n for n, a in ok_out.items() if not a[0]]
            assert failed and rom[dof][f"{key}_constraint"] in failed, (dof, key, failed)
            assert rom[dof][f"{key}_constraint"] in names[rom[dof][f"{key}_limited_by"]]
            # and the reference agrees: the stroke from the base-frame lengths
            if rom[dof][f"{key}_constraint"] == "stroke":
                L_in, L_out = ref.lengths(hexapod, inside)[0], ref.lengths(hexapod, outside)[0]
                act = hexapod.actuator
                assert ((L_in >= act.min_length) & (L_in <= act.max_length)).all()
                assert not ((L_out >= act.min_length) & (L_out <= act.max_length)).all()
