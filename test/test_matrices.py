"""core/matrices.py: from the dynamic mass H to the paper's matrices (eqs. 12-14), the FRM's uncertainty, the delay.

References by hand: a mass-damper H = M' - (i / w) C (eq. 12 inverted), a pure delay exp(-i w tau), and the
first-order variance of a scalar inverse, var(1 / h) = var(h) / |h|^4.
"""
import numpy as np
import pytest

from hexapod_ros.core.matrices import damping, estimate_delay, frm_from_dynamic_mass, remove_delay, total_mass

W = 2 * np.pi * np.linspace(0.4, 2.4, 11)      # rad/s, the lines


def mass_damper(M, C, w=W):
    """H = G^-1 = M' - (i / w) C for (6, 6) M and C at each line (F, 6, 6)."""
    return M[None] - 1j * C[None] / w[:, None, None]


def test_total_mass_and_damping_of_a_mass_damper_eqs_13_14():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(6, 6))
    M = 16.67 * np.eye(6) + 0.1 * (A + A.T)
    C = 3.0 * np.eye(6) + 0.05 * np.abs(A)
    H = mass_damper(M, C)
    np.testing.assert_allclose(total_mass(H), np.broadcast_to(M, H.shape), rtol=1e-14)
    np.testing.assert_allclose(damping(H, W), np.broadcast_to(C, H.shape), rtol=1e-12)
    # one DOF, (F,) arrays: the same formulas
    np.testing.assert_allclose(damping(H[:, 0, 0], W), C[0, 0], rtol=1e-12)


def test_frm_is_the_inverse_and_its_std_is_first_order():
    h, sigma = 2.0 + 0.5j, 1e-3
    H = np.broadcast_to(np.diag([h, 3.0, 4.0, 5.0, 6.0, 7.0]).astype(complex), (3, 6, 6)).copy()
    cov = np.zeros((3, 6, 6, 6, 6), complex)
    cov[:, 0, 0, 0, 0] = sigma ** 2                 # only H_00 is uncertain
    G, std = frm_from_dynamic_mass(H, cov)
    np.testing.assert_allclose(G @ H, np.broadcast_to(np.eye(6), H.shape), atol=1e-14)
    expect = np.zeros((3, 6, 6))
    expect[:, 0, 0] = sigma / abs(h) ** 2
    np.testing.assert_allclose(std, expect, rtol=1e-12, atol=1e-18)


def test_frm_std_matches_a_monte_carlo_spread():
    rng = np.random.default_rng(2)
    H0 = 16.67 * np.eye(6) + rng.normal(scale=0.5, size=(6, 6)) + 1j * rng.normal(scale=0.2, size=(6, 6))
    s = 0.01
    cov = np.zeros((1, 6, 6, 6, 6), complex)
    for i in range(6):
        for j in range(6):
            cov[0, i, j, i, j] = s ** 2             # independent circular noise of variance s^2 on every element
    _, std = frm_from_dynamic_mass(H0[None], cov)
    n = 4000
    dH = (rng.normal(size=(n, 6, 6)) + 1j * rng.normal(size=(n, 6, 6))) * s / np.sqrt(2)
    spread = np.linalg.inv(H0[None] + dH).std(axis=0)
    np.testing.assert_allclose(std[0], spread, rtol=0.08)


def test_a_pure_delay_is_estimated_and_removed():
    tau = 0.0411
    m = np.array([16.67, 16.67, 30.0])
    h = m[None] * np.exp(-1j * W[:, None] * tau)    # (F, 3): each DOF's H_jj, real and positive without delay
    assert estimate_delay(h, W) == pytest.approx(tau, abs=1e-12)
    assert estimate_delay(h[:, 0], W) == pytest.approx(tau, abs=1e-12)
    np.testing.assert_allclose(remove_delay(h, W, tau), np.broadcast_to(m, h.shape).astype(complex), rtol=1e-12)
    # weights: a line drowned in noise (huge std) does not move the estimate
    bad = h.copy()
    bad[3] *= np.exp(1j * 0.5)
    std = np.full(h.shape, 1e-3)
    std[3] = 1e6
    assert estimate_delay(bad, W, std) == pytest.approx(tau, abs=1e-9)
    assert abs(estimate_delay(bad, W) - tau) > 1e-4


def test_a_delay_whose_phase_wraps_is_unwrapped_along_the_lines():
    tau = 0.3                                       # 4.5 rad at the last line: the phase wraps past pi
    h = 16.67 * np.exp(-1j * W[:, None] * tau)
    assert np.ptp(np.angle(h)) > np.pi
    assert estimate_delay(h, W) == pytest.approx(tau, abs=1e-12)
