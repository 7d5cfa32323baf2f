"""Quasi-static inverse dynamics (paper, "Dynamic Modeling", eqs. 7-8): hexapod_ros/core/dynamics.py.

Sign convention (dynamics.py docstring, and the paper): F_i > 0 is tension; l_hat_i points from the base joint to the
platform joint; eq. 7 reads {F, M}_ext = sum_i {l_hat_i, r_i x l_hat_i} F_i with {F, M}_ext the load put on the
platform. The hexapod hangs below its base, so the weight of the platform and payload puts every leg in tension.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hexapod_ros.core import dynamics as D
from hexapod_ros.core import kinematics as K
from hexapod_ros.core.limits import simulate_motions


def _home_lz(h):
    """|l_hat_z| of the legs at home, by hand from the joint positions (all six equal by symmetry)."""
    legs = h.platform_joints + [0, 0, h.platform_home_z] - h.base_joints
    return np.abs(legs[:, 2]) / np.linalg.norm(legs, axis=1)


def test_gravity_is_standard(ref):
    assert D.GRAVITY == ref.G0


@pytest.mark.parametrize("mass", [0.0, 16.67, 250.0])
@pytest.mark.parametrize("datum_z", [0.0, -0.375])
def test_static_centred_payload_at_home(hexapod, mass, datum_z):
    """cg on the z axis, at rest at home: F_i = W_total / (6 |l_hat_z|), all equal, positive (tension)."""
    assert hexapod.platform_cg[0] == hexapod.platform_cg[1] == 0.0  # the configured platform is centred
    payload = D.Payload(mass, (0.0, 0.0, -0.375), ((0.7, 0, 0), (0, 0.7, 0), (0, 0, 0.1)))
    datum = K.Datum.of(hexapod, [0, 0, datum_z, 0, 0, 0])
    out = simulate_motions(datum, [0.0, 0.01, 0.02], np.zeros((3, 6)), payload=payload)
    W = (hexapod.platform_mass + mass) * 9.80665
    expected = W / (6 * _home_lz(hexapod))
    assert expected.min() > 0
    np.testing.assert_allclose(out["force"], np.broadcast_to(expected, (3, 6)), rtol=1e-10, atol=1e-9)


def test_static_off_centre_payload_by_hand(hexapod):
    """A payload off the axis: the solution still balances the weight and its moment about the platform origin."""
    m, cg = 40.0, np.array([0.12, -0.05, -0.3])
    payload = D.Payload(m, tuple(cg), ((1, 0, 0), (0, 1, 0), (0, 0, 1)))
    datum = K.Datum.of(hexapod)
    F = simulate_motions(datum, [0.0, 0.01], np.zeros((2, 6)), payload=payload)["force"][0]
    L, lhat, R = K.inverse_kinematics(datum, np.zeros(6), return_vectors=True)
    r = hexapod.platform_joints  # joints relative to the platform origin (the datum) at home
    w = np.array([0, 0, -9.80665])
    f_total = (hexapod.platform_mass + m) * w
    m_total = np.cross(hexapod.platform_cg, hexapod.platform_mass * w) + np.cross(cg, m * w)
    np.testing.assert_allclose((lhat[0] * F[:, None]).sum(0), f_total, atol=1e-9)
    np.testing.assert_allclose(np.cross(r, lhat[0] * F[:, None]).sum(0), m_total, atol=1e-9)
    assert F.max() - F.min() > 1.0  # no longer shared equally


def _T_and_r(hexapod, poses, datum_t=(0.0, 0.0, 0.0)):
    datum = K.Datum.of(hexapod, list(datum_t) + [0, 0, 0])
    L, lhat, R = K.inverse_kinematics(datum, poses, return_vectors=True)
    r = np.matmul(R, datum.s.T).transpose(0, 2, 1)
    return D.leg_force_matrix(lhat, r), datum


def test_leg_force_matrix_against_reference(hexapod, ref):
    rng = np.random.default_rng(5)
    P = rng.uniform(-1, 1, (50, 6)) * [0.2, 0.2, 0.15, 0.3, 0.3, 0.5]
    T, _ = _T_and_r(hexapod, P, (0.0, 0.0, -0.375))
    assert T.shape == (6, 6, 50)
    T_ref, _ = ref.leg_force_system(hexapod, P, (0.0, 0.0, -0.375))
    np.testing.assert_allclose(T.transpose(2, 0, 1), T_ref, rtol=0, atol=1e-13)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2 ** 31 - 1), st.booleans())
def test_solve_leg_forces_against_linalg_solve(hexapod, ref, seed, precondition):
    rng = np.random.default_rng(seed)
    n = 64
    P = rng.uniform(-1, 1, (n, 6)) * [0.25, 0.25, 0.2, 0.4, 0.4, 0.7]
    load = rng.normal(size=(n, 6)) * [500, 500, 2000, 200, 200, 100]
    T, datum = _T_and_r(hexapod, P)
    pre = None
    if precondition:
        T0, _ = _T_and_r(hexapod, np.zeros((1, 6)))
        pre = np.linalg.inv(T0[:, :, 0])
    F = D.solve_leg_forces(T, load, pre)
    T_ref, _ = ref.leg_force_system(hexapod, P)
    for k in range(n):  # an explicit per-pose solve of eq. 8
        expected = np.linalg.solve(T_ref[k], load[k])
        np.testing.assert_allclose(F[k], expected, rtol=1e-9, atol=1e-7 * np.abs(expected).max())


@pytest.mark.parametrize("n, order, zero_pivot", [(1, "C", False), (4, "F", False), (1, "C", True)])
def test_solve_leg_forces_leaves_the_load_alone(hexapod, n, order, zero_pivot):
    T, _ = _T_and_r(hexapod, np.zeros((n, 6)))
    if zero_pivot:
        T = np.eye(6)[[1, 0, 2, 3, 4, 5]][:, :, None].copy()  # a permutation: the first pivot is zero
    load = np.asarray(np.tile([0.0, 0.0, -500.0, 10.0, 300.0, 0.0], (n, 1)), order=order)
    keep = load.copy()
    F = D.solve_leg_forces(T, load)
    expected = np.linalg.solve(T.transpose(2, 0, 1), keep[..., None])[..., 0]
    np.testing.assert_array_equal(load, keep)
    np.testing.assert_allclose(F, expected, rtol=1e-10, atol=1e-9)


def test_solve_leg_forces_zero_pivot_falls_back_to_pivoting():
    """A system whose first pivot is zero (no preconditioner): the elimination fails there, LAPACK takes over."""
    rng = np.random.default_rng(2)
    A = rng.normal(size=(6, 6, 3))
    A[0, 0, 1] = 0.0  # pose 1: zero first pivot
    A[:, :, 2] = np.eye(6)[[1, 0, 2, 3, 4, 5]]  # pose 2: a permutation, every pivot path hits a zero
    b = rng.normal(size=(3, 6))
    F = D.solve_leg_forces(A, b)
    for k in range(3):
        np.testing.assert_allclose(F[k], np.linalg.solve(A[:, :, k], b[k]), rtol=1e-10, atol=1e-12)
    assert np.isfinite(F).all()


@pytest.mark.parametrize("Fz", [-1000.0, 350.0])
def test_pure_vertical_force_is_shared_equally(hexapod, Fz):
    """A force along z through the axis at home: F_i = Fz / (6 l_hat_z); pushing the platform up (towards the base,
    Fz > 0) compresses the legs (F < 0), pulling it down stretches them."""
    T, _ = _T_and_r(hexapod, np.zeros((1, 6)))
    F = D.solve_leg_forces(T, np.array([[0, 0, Fz, 0, 0, 0]]))[0]
    np.testing.assert_allclose(F, Fz / (6 * -_home_lz(hexapod)), rtol=1e-12)
    assert np.sign(F[0]) == -np.sign(Fz)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=12, max_size=12))
def test_equilibrium_sum_of_leg_forces_is_the_load(hexapod, u):
    u = np.array(u)
    pose = u[:6] * [0.2, 0.2, 0.15, 0.3, 0.3, 0.5]
    load = u[6:] * [800, 800, 3000, 300, 300, 150]
    T, datum = _T_and_r(hexapod, pose[None], (0.0, 0.0, -0.375))
    F = D.solve_leg_forces(T, np.array([load]))[0]
    L, lhat, R = K.inverse_kinematics(datum, pose, return_vectors=True)
    r = (R[0] @ datum.s.T).T  # joints relative to the datum
    np.testing.assert_allclose((lhat[0] * F[:, None]).sum(0), load[:3], rtol=0, atol=1e-8)
    np.testing.assert_allclose(np.cross(r, lhat[0] * F[:, None]).sum(0), load[3:], rtol=0, atol=1e-8)


def test_moving_payload_forces_against_reference(hexapod, ref):
    """The whole chain of "Simulate Motions" (d'Alembert loads, eqs. 7-8) against the reference: loads from finite
    differences of the cg path and of the angular momentum along a smooth move, solved per pose with LAPACK."""
    payload = D.Payload(60.0, (0.05, -0.02, -0.375), ((2.0, 0.1, 0.0), (0.1, 1.5, 0.0), (0.0, 0.0, 0.8)))
    traj = ref.bump([0.08, -0.05, 0.06, 0.15, -0.1, 0.25], 1.0, 1000.0, law=ref.s7)
    t, P = traj.times, traj.poses()
    for datum_t in ((0.0, 0.0, 0.0), (0.0, 0.0, -0.375)):
        datum = K.Datum.of(hexapod, list(datum_t) + [0, 0, 0])
        out = simulate_motions(datum, t, P, payload=payload)
        expected = ref.leg_forces(hexapod, traj, ref.bodies_of(hexapod, payload), datum_t)
        scale = np.abs(expected).max()
        np.testing.assert_allclose(out["force"], expected, rtol=0, atol=1e-4 * scale)
        # the inertia matters here: the forces differ from the static ones by much more than the tolerance
        T_ref, _ = ref.leg_force_system(hexapod, P, datum_t)
        w = np.zeros((t.size, 6))
        datum_pos = ref.datum_home(hexapod, datum_t) + P[:, :3]
        for m, cg, _ in ref.bodies_of(hexapod, payload):
            f = np.array([0, 0, -m * ref.G0])
            cg_pos = ref.datum_home(hexapod, datum_t) + P[:, :3] + ref.rot(P[:, 3:]) @ (cg - np.array(datum_t))
            w[:, :3] += f
            w[:, 3:] += np.cross(cg_pos - datum_pos, f)
        static = np.linalg.solve(T_ref, w[..., None])[..., 0]
        assert np.abs(expected - static).max() > 100 * 1e-4 * scale


@pytest.mark.parametrize("kwargs, match", [
    (dict(mass=-1.0), r"payload\.mass"),
    (dict(mass=float("nan")), r"payload\.mass"),
    (dict(mass=1.0, cg_in_platform=(0.0, 0.0)), r"payload\.cg_in_platform"),
    (dict(mass=1.0, inertia_at_cg=((1, 0.2, 0), (0, 1, 0), (0, 0, 1))), r"inertia_at_cg.*symmetric"),
    (dict(mass=1.0, inertia_at_cg=((1, 0, 0), (0, -1, 0), (0, 0, 1))), r"inertia_at_cg.*positive semi-definite"),
    (dict(mass=1.0, inertia_at_cg=((1, 0, 0), (0, 1, 0))), r"payload\.inertia_at_cg"),
])
def test_payload_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        D.Payload(**kwargs)


def test_rigid_body_load_by_hand():
    """A 10 kg body, cg 0.2 m along x from the datum, spinning about z at 2 rad/s while accelerating up at 1 m/s^2
    and about z at 3 rad/s^2: f = m (g - a_cg) with the centripetal -omega^2 r term, M = r x f - I alpha."""
    m, r = 10.0, np.array([0.2, 0.0, 0.0])
    inertia = np.diag([0.3, 0.4, 0.5])
    w, al, acc = np.array([[0, 0, 2.0]]), np.array([[0, 0, 3.0]]), np.array([[0, 0, 1.0]])
    g = np.array([0, 0, -9.80665])
    out = D.rigid_body_load(m, r, inertia, np.eye(3)[None], w, al, acc, g)[0]
    a_cg = np.array([-4.0 * 0.2, 3.0 * 0.2, 1.0])  # centripetal -w^2 r, tangential alpha x r, and the lift
    f = m * (g - a_cg)
    np.testing.assert_allclose(out[:3], f, atol=1e-12)
    np.testing.assert_allclose(out[3:], np.cross(r, f) - np.array([0, 0, 0.5 * 3.0]), atol=1e-12)
    assert math.isclose(out[2], -10.0 * (9.80665 + 1.0), rel_tol=1e-14)
