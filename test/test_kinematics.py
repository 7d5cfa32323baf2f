"""Kinematics (paper, "Hexapod Kinematic Modeling" eqs. 5-6 and "Joint Kinematics"): hexapod_ros/core/kinematics.py.

Expected values come from hand calculations on the configured geometry (read from the loaded Hexapod, never
hard-coded), from the reference math of conftest.py, or from finite differences.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from hexapod_ros.core import kinematics as K

DEG = math.pi / 180.0
angles = st.floats(-math.pi, math.pi, allow_nan=False)


# ------------------------------------------------------------------------------------------- eq. 5
@settings(max_examples=60, deadline=None)
@given(angles, st.floats(-1.5, 1.5), angles)
def test_rotation_matrix_is_eq5_and_zyx(ref, roll, pitch, yaw):
    R = K.rotation_matrix([roll, pitch, yaw])
    np.testing.assert_allclose(R, ref.eq5(roll, pitch, yaw), rtol=0, atol=1e-14)
    np.testing.assert_allclose(R, ref.rz(yaw) @ ref.ry(pitch) @ ref.rx(roll), rtol=0, atol=1e-14)
    np.testing.assert_allclose(R @ R.T, np.eye(3), rtol=0, atol=1e-14)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-13)


def test_rotation_matrix_hand_values_and_broadcasting(ref):
    # a quarter turn about each axis alone
    np.testing.assert_allclose(K.rotation_matrix([math.pi / 2, 0, 0]), [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-15)
    np.testing.assert_allclose(K.rotation_matrix([0, math.pi / 2, 0]), [[0, 0, 1], [0, 1, 0], [-1, 0, 0]], atol=1e-15)
    np.testing.assert_allclose(K.rotation_matrix([0, 0, math.pi / 2]), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    # roll is applied first: R e_y for roll 90 then yaw 90 is e_z (roll takes y to z, yaw leaves z alone)
    np.testing.assert_allclose(K.rotation_matrix([math.pi / 2, 0, math.pi / 2]) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    rpy = np.random.default_rng(3).uniform(-2, 2, size=(4, 5, 3))
    R = K.rotation_matrix(rpy)
    assert R.shape == (4, 5, 3, 3)
    np.testing.assert_allclose(R, ref.rot(rpy), atol=1e-14)


# ---------------------------------------------------------------------------------- eq. 6, by hand
def test_home_lengths_are_joint_distances(hexapod):
    datum = K.Datum.of(hexapod)
    home_joints = hexapod.platform_joints + np.array([0.0, 0.0, hexapod.platform_home_z])
    expected = np.linalg.norm(home_joints - hexapod.base_joints, axis=1)
    L = K.inverse_kinematics(datum, np.zeros(6))
    assert L.shape == (1, 6)
    np.testing.assert_allclose(L[0], expected, rtol=0, atol=1e-14)
    # the CSSP layout is symmetric: all six are equal, and home lies within the stroke
    np.testing.assert_allclose(L[0], L[0, 0], rtol=0, atol=1e-12)
    assert hexapod.actuator.min_length < L[0, 0] < hexapod.actuator.max_length


@pytest.mark.parametrize("dz", [-0.2, -0.05, 0.0, 0.03, 0.15])
def test_pure_z_translation(hexapod, dz):
    b, p = hexapod.base_joints, hexapod.platform_joints
    d = np.hypot(p[:, 0] - b[:, 0], p[:, 1] - b[:, 1])  # horizontal reach of each leg
    hz = hexapod.platform_home_z + p[:, 2] - b[:, 2]  # vertical component at home (negative: hanging)
    expected = np.sqrt(d ** 2 + (hz + dz) ** 2)
    for datum_t in ([0, 0, 0], [0, 0, -0.375], [0.1, -0.05, 0.2]):  # a translation does not care about the datum
        L = K.inverse_kinematics(K.Datum.of(hexapod, datum_t + [0, 0, 0]), [0, 0, dz, 0, 0, 0])
        np.testing.assert_allclose(L[0], expected, rtol=0, atol=1e-13)


@pytest.mark.parametrize("yaw_deg", [-30.0, -5.0, 12.0, 40.0])
def test_yaw_about_a_datum_on_the_axis(hexapod, yaw_deg):
    """Yaw about a datum on the z axis (the paper's cylinder cg, 37.5 cm below) is yaw about the platform centre."""
    psi = yaw_deg * DEG
    c, s = math.cos(psi), math.sin(psi)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    joints = hexapod.platform_joints @ Rz.T + [0, 0, hexapod.platform_home_z]
    expected = np.linalg.norm(joints - hexapod.base_joints, axis=1)
    for datum in ([0, 0, 0, 0, 0, 0], [0, 0, -0.375, 0, 0, 0]):
        L = K.inverse_kinematics(K.Datum.of(hexapod, datum), [0, 0, 0, 0, 0, psi])[0]
        np.testing.assert_allclose(L, expected, rtol=0, atol=1e-13)
    # three-fold symmetry: legs 1, 3, 5 agree, and 2, 4, 6; the mirror symmetry of a pair swaps them with -yaw
    np.testing.assert_allclose(L[0::2], L[0], atol=1e-12)
    np.testing.assert_allclose(L[1::2], L[1], atol=1e-12)
    Lm = K.inverse_kinematics(K.Datum.of(hexapod), [0, 0, 0, 0, 0, -psi])[0]
    np.testing.assert_allclose(Lm[0], L[1], atol=1e-12)


@pytest.mark.parametrize("datum_yaw_deg", [0.0, 25.0, -90.0])
def test_yawed_datum_frame(hexapod, datum_yaw_deg):
    """A datum at (0, 0, -0.375) whose axes are yawed: at zero pose every length is the home length (all equal by
    symmetry), a z move is a pure z move, and an x move goes along the datum's turned x axis."""
    a = datum_yaw_deg * DEG
    datum = K.Datum.of(hexapod, [0, 0, -0.375, 0, 0, a])
    home = K.inverse_kinematics(K.Datum.of(hexapod), np.zeros(6))[0]
    np.testing.assert_allclose(K.inverse_kinematics(datum, np.zeros(6))[0], home, atol=1e-13)
    np.testing.assert_allclose(K.inverse_kinematics(datum, [0, 0, 0.05, 0, 0, 0])[0],
                               K.inverse_kinematics(K.Datum.of(hexapod), [0, 0, 0.05, 0, 0, 0])[0], atol=1e-13)
    L = K.inverse_kinematics(datum, [0.1, 0, 0, 0, 0, 0])[0]
    joints = hexapod.platform_joints + [0.1 * math.cos(a), 0.1 * math.sin(a), hexapod.platform_home_z]
    np.testing.assert_allclose(L, np.linalg.norm(joints - hexapod.base_joints, axis=1), atol=1e-13)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=6, max_size=6), st.sampled_from([0.0, -0.375, 0.2]))
def test_ik_matches_base_frame_reference(hexapod, ref, u, dz):
    pose = np.array(u) * [0.3, 0.3, 0.25, 0.5, 0.5, 0.8]
    L, lhat, R = K.inverse_kinematics(K.Datum.of(hexapod, [0, 0, dz, 0, 0, 0]), pose, return_vectors=True)
    legs = ref.legs_in_base(hexapod, pose, [0, 0, dz])
    np.testing.assert_allclose(L, np.linalg.norm(legs, axis=-1), rtol=0, atol=1e-13)
    np.testing.assert_allclose(lhat, legs / np.linalg.norm(legs, axis=-1, keepdims=True), rtol=0, atol=1e-13)
    np.testing.assert_allclose(R[0], ref.rot(pose[3:]), atol=1e-14)


def test_datum_platform_pose_in_base(hexapod, ref):
    """The platform's transform for a datum pose puts the platform joints where the reference puts them."""
    datum = K.Datum.of(hexapod, [0.02, -0.01, -0.375, 0, 0, 0])
    pose = np.array([0.05, -0.02, 0.03, 0.1, -0.08, 0.2])
    T = datum.platform_pose_in_base(pose)[0]
    joints = hexapod.platform_joints @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(joints, ref.joints_in_base(hexapod, pose, [0.02, -0.01, -0.375])[0], atol=1e-13)


# --------------------------------------------------------------------------- forward kinematics
def _reachable(hexapod, pose):
    L = K.inverse_kinematics(K.Datum.of(hexapod), pose)[0]
    return bool(((L >= hexapod.actuator.min_length) & (L <= hexapod.actuator.max_length)).all())


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(st.lists(st.floats(-1, 1), min_size=6, max_size=6))
def test_ik_fk_round_trip(hexapod, u):
    pose = np.array(u) * [0.25, 0.25, 0.2, 0.35, 0.35, 0.6]
    assume(_reachable(hexapod, pose))
    datum = K.Datum.of(hexapod)
    L = K.inverse_kinematics(datum, pose)
    back = K.forward_kinematics(datum, L)  # from home
    np.testing.assert_allclose(back[0], pose, rtol=0, atol=1e-9)
    np.testing.assert_allclose(K.inverse_kinematics(datum, back), L, rtol=0, atol=1e-11)


def test_fk_batch_with_a_datum(hexapod):
    rng = np.random.default_rng(11)
    datum = K.Datum.of(hexapod, [0, 0, -0.375, 0, 0, 0])
    P = rng.uniform(-1, 1, size=(400, 6)) * [0.1, 0.1, 0.08, 0.1, 0.1, 0.2]
    L = K.inverse_kinematics(datum, P)
    np.testing.assert_allclose(K.forward_kinematics(datum, L), P, rtol=0, atol=1e-9)


def test_fk_unreachable_lengths(hexapod):
    datum = K.Datum.of(hexapod)
    # every platform joint within 1 cm of its base joint: impossible for a platform half the size of the base
    with pytest.raises(K.KinematicsError, match="did not converge"):
        K.forward_kinematics(datum, np.full(6, 0.01))
    good = K.inverse_kinematics(datum, np.zeros(6))[0]
    with pytest.raises(K.KinematicsError, match=r"did not converge for 1 sample.*\[1\]"):
        K.forward_kinematics(datum, np.stack([good, np.full(6, 0.01), good]))


def test_fk_singular_jacobian_is_a_kinematics_error(hexapod):
    datum = K.Datum.of(hexapod)
    # (a) from home: one leg twice as long as the other five (no pose has these lengths)
    with pytest.raises(K.KinematicsError, match="did not converge"):
        K.forward_kinematics(datum, [[1.0, 1.0, 1.0, 1.0, 1.0, 2.0]])
    # (b) any geometry: start the iteration with the platform joints in the plane of the base joints, where every
    # leg is horizontal and the Jacobian has no z column
    z_plane = hexapod.base_joints[0, 2] - hexapod.platform_joints[0, 2] - hexapod.platform_home_z
    home_lengths = K.inverse_kinematics(datum, np.zeros(6))
    with pytest.raises(K.KinematicsError):
        K.forward_kinematics(datum, home_lengths, initial=[0, 0, z_plane, 0, 0, 0])


@pytest.mark.parametrize("lengths, match", [
    (np.zeros((2, 5)), r"lengths: expected shape \(N, 6\)"),
    (np.zeros((2, 6, 1)), r"lengths: expected shape \(N, 6\)"),
    ([[1.2] * 5 + [float("nan")]], "not finite"),
    ([[1.2] * 5 + [float("inf")], [1.2] * 6], "1 sample"),
])
def test_fk_bad_lengths(hexapod, lengths, match):
    with pytest.raises(K.KinematicsError, match=match):
        K.forward_kinematics(K.Datum.of(hexapod), lengths)


# ---------------------------------------------------------------------------- derivatives
def _fd_jacobian(datum, pose, h=1e-6):
    J = np.empty((6, 6))
    for k in range(6):
        e = np.zeros(6)
        e[k] = h
        J[:, k] = (K.inverse_kinematics(datum, pose + e)[0] - K.inverse_kinematics(datum, pose - e)[0]) / (2 * h)
    return J


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=6, max_size=6), st.sampled_from([0.0, -0.375]))
def test_pose_jacobian_against_finite_differences(hexapod, u, dz):
    pose = np.array(u) * [0.2, 0.2, 0.15, 0.4, 0.4, 0.6]
    datum = K.Datum.of(hexapod, [0, 0, dz, 0, 0, 0])
    J = K.pose_jacobian(datum, pose)[0]
    np.testing.assert_allclose(J, _fd_jacobian(datum, pose), rtol=0, atol=1e-8)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=18, max_size=18), st.sampled_from([0.0, -0.375]))
def test_actuator_rates_against_finite_differences(hexapod, ref, u, dz):
    u = np.array(u)
    p0 = u[:6] * [0.2, 0.2, 0.15, 0.4, 0.4, 0.6]
    v = u[6:12] * [0.5, 0.5, 0.5, 1.0, 1.0, 1.0]
    a = u[12:] * [5.0, 5.0, 5.0, 8.0, 8.0, 8.0]
    datum = K.Datum.of(hexapod, [0, 0, dz, 0, 0, 0])
    L, Ld, Ldd = K.actuator_rates(datum, p0, v, a)
    # the pose path p(t) = p0 + v t + a t^2 / 2 through the reference lengths (base frame)
    h = 1e-4
    Lm2, Lm1, L0, Lp1, Lp2 = [ref.lengths(hexapod, p0 + v * t + 0.5 * a * t * t, [0, 0, dz])[0]
                              for t in (-2 * h, -h, 0.0, h, 2 * h)]
    np.testing.assert_allclose(L[0], L0, atol=1e-13)
    # the rate by the fourth-order central difference: the second-order one's error, h^2 / 6 times the third
    # derivative, reached 1e-7 (the tolerance) at 1 m/s and 8 rad/s^2 in a hypothesis example
    np.testing.assert_allclose(Ld[0], (Lm2 - 8 * Lm1 + 8 * Lp1 - Lp2) / (12 * h), rtol=0, atol=1e-7)
    np.testing.assert_allclose(Ldd[0], (Lp1 - 2 * L0 + Lm1) / h ** 2, rtol=0, atol=2e-5)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=9, max_size=9))
def test_angular_velocity_and_acceleration_against_rotation_matrices(ref, u):
    u = np.array(u)
    e0, ed, edd = u[:3] * [1.0, 1.2, 3.0], u[3:6] * 2.0, u[6:] * 5.0
    h = 1e-5

    def R(t):
        return ref.rot(e0 + ed * t + 0.5 * edd * t * t)

    def omega(t):  # omega^ = dR/dt R^T
        return ref.vee((R(t + h) - R(t - h)) / (2 * h) @ R(t).T)

    E = K.euler_rate_matrix(e0)
    assert E.shape == (1, 3, 3)
    np.testing.assert_allclose(E[0] @ ed, omega(0.0), rtol=0, atol=1e-8)
    np.testing.assert_allclose(K.angular_velocity(e0, ed)[0], omega(0.0), rtol=0, atol=1e-8)
    # the skew part is all there is: dR/dt R^T is skew-symmetric
    W = (R(h) - R(-h)) / (2 * h) @ R(0.0).T
    np.testing.assert_allclose(W, -W.T, atol=1e-8)
    H = 1e-3
    alpha_fd = (omega(H) - omega(-H)) / (2 * H)
    np.testing.assert_allclose(K.angular_acceleration(e0, ed, edd)[0], alpha_fd, rtol=0, atol=5e-5)


# ---------------------------------------------------------------------------- U-joint angles
@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=6, max_size=6))
def test_ujoint_angles_paper_construction(hexapod, ref, u):
    pose = np.array(u) * [0.2, 0.2, 0.15, 0.3, 0.3, 0.5]
    datum = K.Datum.of(hexapod)
    L, lhat, R = K.inverse_kinematics(datum, pose, return_vectors=True)
    ab, cd = K.ujoint_angles(datum, lhat, R)
    assert ab.shape == cd.shape == (1, 6, 2)
    legs = ref.legs_in_base(hexapod, pose)[0]
    l_dir = legs / np.linalg.norm(legs, axis=1, keepdims=True)
    Rr = ref.rot(pose[3:])
    for i in range(6):
        # AB: fixed axis and normal in base, direction away from the joint is base -> platform
        a_ab = ref.ujoint_paper(hexapod.ab_axis[i], hexapod.ab_normal, l_dir[i])
        # CD: axis and normal turn with the platform, direction away from the joint is platform -> base
        a_cd = ref.ujoint_paper(Rr @ hexapod.cd_axis[i], Rr @ hexapod.cd_normal, -l_dir[i])
        np.testing.assert_allclose(ab[0, i], a_ab, atol=1e-12)
        np.testing.assert_allclose(cd[0, i], a_cd, atol=1e-12)
        # sin(beta) = l . u
        assert math.sin(ab[0, i, 1]) == pytest.approx(float(l_dir[i] @ hexapod.ab_axis[i]), abs=1e-13)
        assert math.sin(cd[0, i, 1]) == pytest.approx(float(-l_dir[i] @ (Rr @ hexapod.cd_axis[i])), abs=1e-13)


def test_ujoint_angles_zero_along_the_plate_normal(hexapod):
    """Base joints moved straight above the platform joints: every leg is along the plate normals at home."""
    b = hexapod.base_joints.copy()
    b[:, :2] = hexapod.platform_joints[:, :2]
    h = dataclasses.replace(hexapod, base_joints=b)
    datum = K.Datum.of(h)
    L, lhat, R = K.inverse_kinematics(datum, np.zeros(6), return_vectors=True)
    np.testing.assert_allclose(lhat[0], np.tile(h.ab_normal, (6, 1)), atol=1e-15)
    ab, cd = K.ujoint_angles(datum, lhat, R)
    np.testing.assert_allclose(ab, 0.0, atol=1e-15)
    np.testing.assert_allclose(cd, 0.0, atol=1e-15)
    # a pure z move keeps the legs vertical; yawing the platform tilts them: both joints of every leg turn
    _, lz, Rz_ = K.inverse_kinematics(datum, [0, 0, 0.1, 0, 0, 0], return_vectors=True)
    np.testing.assert_allclose(np.concatenate(K.ujoint_angles(datum, lz, Rz_)), 0.0, atol=1e-15)
    _, ly, Ry_ = K.inverse_kinematics(datum, [0, 0, 0, 0, 0, 0.2], return_vectors=True)
    ab, cd = K.ujoint_angles(datum, ly, Ry_)
    assert (np.abs(ab).max(axis=-1) > 1e-3).all() and (np.abs(cd).max(axis=-1) > 1e-3).all()


def test_ujoint_hand_case_one_leg_tilted(hexapod, ref):
    """A leg tilted from the plate normal n by 10 deg towards the first axis u has (alpha, beta) = (0, 10 deg);
    tilted towards w = n x u it has (-10 deg, 0): turning n about u by alpha gives cos(alpha) n - sin(alpha) w."""
    datum = K.Datum.of(hexapod)
    n = hexapod.ab_normal
    u0, u1 = hexapod.ab_axis[0], hexapod.ab_axis[1]
    w1 = np.cross(n, u1)
    t = 10 * DEG
    lhat = np.tile(n, (1, 6, 1))
    lhat[0, 0] = math.cos(t) * n + math.sin(t) * u0
    lhat[0, 1] = math.cos(t) * n + math.sin(t) * w1
    ab, _ = K.ujoint_angles(datum, lhat, np.eye(3)[None])
    np.testing.assert_allclose(ab[0, 0], [0.0, t], atol=1e-14)
    np.testing.assert_allclose(ab[0, 1], [-t, 0.0], atol=1e-14)
    np.testing.assert_allclose(ab[0, 1], ref.ujoint_paper(u1, n, lhat[0, 1]), atol=1e-14)
    np.testing.assert_allclose(ab[0, 2:], 0.0, atol=1e-14)  # the other legs along the normal


# -------------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("poses, match", [
    ([0, 0, float("nan"), 0, 0, 0], r"poses: sample 0 has a non-finite z"),
    ([[0] * 6, [0, 0, 0, 0, float("inf"), 0]], r"sample 1 has a non-finite pitch"),
    ([[0] * 6, [0] * 6, [float("-inf")] * 6], r"sample 2 .* 1 sample\(s\) affected"),
    (np.zeros((3, 5)), r"expected shape \(N, 6\).*got \(3, 5\)"),
    (np.zeros((2, 3, 6)), r"expected shape \(N, 6\).*got \(2, 3, 6\)"),
    (np.zeros(7), r"expected shape \(N, 6\).*got \(7,\)"),
    (5.0, r"expected shape \(N, 6\)"),
])
def test_bad_poses(hexapod, poses, match):
    datum = K.Datum.of(hexapod)
    with pytest.raises(K.KinematicsError, match=match):
        K.inverse_kinematics(datum, poses)
    with pytest.raises(K.KinematicsError, match=match):
        K.pose_jacobian(datum, poses)
    with pytest.raises(K.KinematicsError, match=match):
        K.actuator_rates(datum, poses, np.zeros(6), np.zeros(6))


def test_bad_datum_and_initial(hexapod):
    with pytest.raises(K.KinematicsError, match=r"datum_in_platform: expected shape"):
        K.Datum.of(hexapod, [0, 0, -0.375])
    with pytest.raises(K.KinematicsError, match=r"datum_in_platform: sample 0 has a non-finite roll"):
        K.Datum.of(hexapod, [0, 0, 0, float("nan"), 0, 0])
    L = K.inverse_kinematics(K.Datum.of(hexapod), np.zeros(6))
    with pytest.raises(K.KinematicsError, match=r"initial: sample 0 has a non-finite x"):
        K.forward_kinematics(K.Datum.of(hexapod), L, initial=[float("nan"), 0, 0, 0, 0, 0])


def test_ragged_poses(hexapod):
    with pytest.raises(K.KinematicsError, match=r"expected shape \(N, 6\)"):
        K.inverse_kinematics(K.Datum.of(hexapod), [[0, 0, 0, 0, 0, 0], [0, 0, 0]])


@pytest.mark.parametrize("pose_dot, pose_ddot", [
    (np.zeros((2, 6)), np.full((2, 6), np.nan)),
    (np.zeros((3, 6)), np.zeros((2, 6))),
])
def test_actuator_rates_bad_derivatives(hexapod, pose_dot, pose_ddot):
    with pytest.raises(K.KinematicsError):
        K.actuator_rates(K.Datum.of(hexapod), np.zeros((2, 6)), pose_dot, pose_ddot)
