"""core/loadcell.py: wrenches between frames fixed in the platform, the payload's solid mass matrix about the datum
and its weight as the datum sees it. References by hand: elementary rotations (test/reference.py), the force and
moment of a point mass written out, f = m (a + alpha x r), tau = r x f + I alpha."""
import numpy as np
import pytest

import reference as ref
from hexapod_ros.core.loadcell import (cg_about_datum, gravity_in_body, gravity_in_datum_home, skew,
                                       solid_mass_matrix, weight_wrench, wrench_transform_matrix)

RNG = np.random.default_rng(11)


def test_skew_is_the_cross_product():
    v, w = RNG.normal(size=(4, 3)), RNG.normal(size=(4, 3))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", skew(v), w), np.cross(v, w), atol=1e-14)


def test_a_wrench_moved_between_frames_keeps_its_force_and_shifts_its_moment():
    S = np.array([0.01, -0.02, 0.15, 0.1, -0.05, 0.3])     # source (the load cell) in platform
    D = np.array([0.0, 0.03, -0.2, 0.0, 0.2, -0.1])        # destination (the datum) in platform
    W = RNG.normal(size=6)
    RS, RD = ref.rot(S[3:]), ref.rot(D[3:])
    f_p, tau_p = RS @ W[:3], RS @ W[3:]                    # in platform axes, about S's origin
    expect = np.concatenate([RD.T @ f_p, RD.T @ (tau_p + np.cross(S[:3] - D[:3], f_p))])
    X = wrench_transform_matrix(S, D)
    np.testing.assert_allclose(X @ W, expect, atol=1e-13)
    np.testing.assert_allclose(wrench_transform_matrix(D, S) @ X, np.eye(6), atol=1e-13)   # there and back
    np.testing.assert_allclose(wrench_transform_matrix(S, S), np.eye(6), atol=1e-14)


def test_the_solid_mass_matrix_is_newton_and_euler_about_the_datum():
    m, r = 16.67, np.array([0.02, -0.01, -0.3])
    A = RNG.normal(size=(3, 3))
    I_cg = A @ A.T + np.eye(3)
    M = solid_mass_matrix(m, r, I_cg)
    a, alpha = RNG.normal(size=3), RNG.normal(size=3)      # datum acceleration and angular acceleration (at rest)
    f = m * (a + np.cross(alpha, r))
    tau = np.cross(r, f) + I_cg @ alpha
    np.testing.assert_allclose(M @ np.concatenate([a, alpha]), np.concatenate([f, tau]), atol=1e-12)
    np.testing.assert_allclose(M, M.T, atol=1e-14)
    assert np.linalg.eigvalsh(M).min() > 0


def test_the_weight_rotates_with_the_datum():
    m, r, g = 5.0, np.array([0.1, 0.0, -0.2]), 9.80665
    rpy = np.array([[0.0, 0.0, 0.0], [0.2, -0.1, 0.5], [-0.3, 0.25, -1.0]])
    R = ref.rot(rpy)
    g_home = np.array([0.0, 0.0, -g])
    W = weight_wrench(m, r, R, g_home)
    g_body = np.einsum("nji,j->ni", R, g_home)
    np.testing.assert_allclose(W[:, :3], m * g_body, atol=1e-12)
    np.testing.assert_allclose(W[:, 3:], np.cross(r, m * g_body), atol=1e-12)
    np.testing.assert_allclose(gravity_in_body(rpy, g_home), g_body, atol=1e-14)          # the vertical shortcut
    tilted = np.array([0.3, -0.2, -9.7])
    np.testing.assert_allclose(gravity_in_body(rpy, tilted), np.einsum("nji,j->ni", R, tilted), atol=1e-13)


def test_cg_and_gravity_in_the_datum_axes():
    datum = np.array([0.0, 0.0, -0.375, 0.0, 0.0, np.pi / 2])
    np.testing.assert_allclose(cg_about_datum([0.1, 0.0, -0.375], datum), [0.0, -0.1, 0.0], atol=1e-15)
    np.testing.assert_allclose(gravity_in_datum_home(datum, 9.8), [0, 0, -9.8], atol=1e-15)
    np.testing.assert_allclose(gravity_in_datum_home([0, 0, 0, np.pi / 2, 0, 0], 9.8), [0, -9.8, 0], atol=1e-14)
    assert gravity_in_datum_home(np.zeros(6), 9.8)[2] == pytest.approx(-9.8)
