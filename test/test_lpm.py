"""core/lpm.py, the robust Local Polynomial Method (Pintelon and Schoukens 2012, ch. 7), on DFTs built by hand:
excited bins k P carrying a known value plus a polynomial transient, non-excited neighbours carrying the transient
(and noise) only; H = Y U^-1 and its covariance; the average over realizations. (The errors-in-variables extension
is tested in test_lpm_eiv.py.)"""
import numpy as np
import pytest

from hexapod_ros.core.lpm import (FrmEstimate, LpmError, average_realizations, frm_realization, local_polynomial,
                                  neighbour_offsets)

P = 4                       # periods in the record
LINES = np.array([3, 7, 12, 20])
N_BINS = 200


def test_neighbours_skip_every_harmonic_bin_and_the_edges():
    assert list(neighbour_offsets(12, 4, 2, N_BINS)) == [-2, -1, 1, 2]
    assert list(neighbour_offsets(8, 2, 2, N_BINS)) == [-3, -1, 1, 3]          # even offsets are harmonics
    assert list(neighbour_offsets(2, 3, 2, N_BINS)) == [-1, 1, 2, 4]           # bin 0 (DC) is not a neighbour
    assert list(neighbour_offsets(N_BINS - 1, 3, 2, N_BINS)) == [-5, -4, -2, -1]      # nor bins past the end
    assert list(neighbour_offsets(N_BINS - 2, 3, 2, N_BINS)) == [-4, -2, -1, 1]
    with pytest.raises(LpmError, match="at least 2 whole periods"):
        neighbour_offsets(5, 1, 2, N_BINS)
    with pytest.raises(LpmError, match="non-excited neighbours"):
        neighbour_offsets(2, 2, 4, 8)


def _record(values, transient, noise=None):
    """A DFT (N_BINS, n_y): at each line's bin c = k P the value plus the transient's T(0), on every other bin near
    it the transient T(r) alone (plus noise)."""
    n_y = values.shape[1]
    Y = np.zeros((N_BINS, n_y), complex)
    for f, k in enumerate(LINES):
        c = k * P
        for r in range(-8, 9):
            Y[c + r] = transient(f, r)
        Y[c] += values[f]
    return Y if noise is None else Y + noise


def test_a_transient_of_the_polynomial_degree_is_removed_exactly():
    rng = np.random.default_rng(0)
    values = rng.normal(size=(LINES.size, 2)) + 1j * rng.normal(size=(LINES.size, 2))
    coef = rng.normal(size=(LINES.size, 3, 2)) + 1j * rng.normal(size=(LINES.size, 3, 2))

    def quad(f, r):
        return coef[f, 0] + coef[f, 1] * r + coef[f, 2] * r ** 2

    Yc, C, T, dof = local_polynomial(_record(values, quad), LINES, P, degree=2)
    assert dof == 2 * 6 - 3                                                    # n_side = 2 (R + 1) = 6
    np.testing.assert_allclose(Yc, values, atol=1e-12)
    np.testing.assert_allclose(T, coef[:, 0], atol=1e-12)
    np.testing.assert_allclose(C, 0.0, atol=1e-24)
    # degree None: no suppression, the excited bin as it is
    Yc0, _, T0, _ = local_polynomial(_record(values, quad), LINES, P, degree=None)
    np.testing.assert_allclose(Yc0, values + coef[:, 0], atol=1e-12)
    assert not T0.any()


def test_the_noise_covariance_is_estimated_from_the_neighbours():
    rng = np.random.default_rng(3)
    sigma = np.array([0.5, 2.0])
    values = np.zeros((LINES.size, 2))
    acc, n = np.zeros((2, 2)), 300
    for _ in range(n):
        noise = (rng.normal(size=(N_BINS, 2)) + 1j * rng.normal(size=(N_BINS, 2))) * sigma / np.sqrt(2)
        _, C, _, _ = local_polynomial(_record(values, lambda f, r: 0.0, noise), LINES, P, degree=0, n_side=4)
        acc += C.mean(axis=0).real
    # degree 0 with 8 neighbours: C = C_V (1 + w0), w0 = 1/8, C_V = diag(sigma^2)
    np.testing.assert_allclose(np.diag(acc / n), sigma ** 2 * (1 + 1 / 8), rtol=0.05)
    assert abs(acc[0, 1] / n) < 0.05 * np.prod(sigma)                        # the outputs' noises independent


def test_bad_arguments_are_named():
    Y = np.zeros((N_BINS, 1), complex)
    with pytest.raises(LpmError, match="degree"):
        local_polynomial(Y, LINES, P, degree=-1)
    with pytest.raises(LpmError, match="too small"):
        local_polynomial(Y, LINES, P, degree=2, n_side=1)
    with pytest.raises(LpmError, match="beyond the record"):
        local_polynomial(Y, np.array([N_BINS]), P)


def test_frm_is_y_times_u_inverse_with_its_covariance():
    rng = np.random.default_rng(5)
    F, n_y, n_u = 3, 6, 2
    H0 = rng.normal(size=(F, n_y, n_u)) + 1j * rng.normal(size=(F, n_y, n_u))
    u = np.array([2.0, 0.5j])
    U = np.broadcast_to(np.diag(u), (F, n_u, n_u)).copy()      # experiment e excites input e alone
    s2 = np.array([1e-2, 4e-2])                                 # each experiment's output noise variance
    C = np.stack([s2[e] * np.broadcast_to(np.eye(n_y), (F, n_y, n_y)) for e in range(n_u)])
    H, cov = frm_realization(H0 @ U, U, C)
    np.testing.assert_allclose(H, H0, atol=1e-13)
    # column j of H comes from experiment j alone: var(H_ij) = s2_j / |u_j|^2, columns uncorrelated
    var = np.einsum("fijij->fij", cov).real
    np.testing.assert_allclose(var, np.broadcast_to(s2 / np.abs(u) ** 2, (F, n_y, n_u)), rtol=1e-12)
    assert np.allclose(cov[:, :, 0, :, 1], 0.0)


def test_a_singular_input_matrix_or_wrong_shapes_are_refused():
    F = 2
    U = np.ones((F, 2, 2))                                      # two experiments with the same input
    with pytest.raises(LpmError, match="singular"):
        frm_realization(np.zeros((F, 6, 2)), U, np.zeros((2, F, 6, 6)))
    with pytest.raises(LpmError, match="shapes"):
        frm_realization(np.zeros((F, 6, 2)), np.eye(2)[None].repeat(F, 0), np.zeros((2, F, 5, 5)))


def test_realizations_average_with_the_noise_and_the_total_covariance():
    H = np.array([1.0, 3.0]).reshape(2, 1, 1, 1).astype(complex)           # M = 2 realizations, one element
    cov = np.full((2, 1, 1, 1, 1, 1), 0.5, complex)
    est = average_realizations(H, cov)
    assert isinstance(est, FrmEstimate)
    assert est.H[0, 0, 0] == 2.0
    assert est.cov_noise[0, 0, 0, 0, 0] == pytest.approx(0.25)              # sum / M^2
    assert est.cov_total[0, 0, 0, 0, 0] == pytest.approx(1.0)               # sample variance 2, over M
    assert est.std_noise[0, 0, 0] == pytest.approx(0.5) and est.std_total[0, 0, 0] == pytest.approx(1.0)
    one = average_realizations(H[:1], cov[:1])
    assert one.cov_total is None and one.std_total is None and one.H[0, 0, 0] == 1.0
