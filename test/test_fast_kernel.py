"""The compiled kernels of the trajectory check against the numpy reference implementation."""
import numpy as np
import pytest

from hexapod_ros.core import _fast
from hexapod_ros.core.dynamics import GRAVITY, Payload

from hexapod_ros.core.kinematics import Datum
from hexapod_ros.core.limits import home_precondition, motion_arrays, platform_loads, pose_derivatives




def _random_motion(seed, n=1500, rate=500.0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    P = np.zeros((n, 6))
    amp = np.array([0.08, 0.08, 0.06, 0.15, 0.15, 0.3])
    for k in range(6):
        f = rng.uniform(0.2, 2.0, 3)
        ph = rng.uniform(0, 2 * np.pi, 3)
        P[:, k] = amp[k] * np.sin(2 * np.pi * f[None] * t[:, None] + ph).sum(1) / 3
    return t, P


def _kernel(h, datum, t, P, payload, table, ext=None):
    V, A = _fast.central_derivatives(t, P, 2)
    loads = platform_loads(datum, payload)
    n = P.shape[0]
    L, stats, idx = np.empty((n, 6)), np.empty((n, 8)), np.zeros((n, 6), dtype=np.int64)
    _fast.check_kernel(
        P, V, A, datum.s, datum.b, datum.ab_axis, np.cross(datum.ab_normal, datum.ab_axis), datum.ab_normal,
        datum.cd_axis, np.cross(datum.cd_normal, datum.cd_axis), datum.cd_normal,
        np.array([ld[0] for ld in loads]), np.array([ld[1] for ld in loads]).reshape(-1, 3),
        np.array([ld[2] for ld in loads]).reshape(-1, 3, 3), datum.M.T @ np.array([0.0, 0.0, -GRAVITY]),
        ext if ext is not None else np.zeros((1, 6)), ext is not None, table.values, 1.0 / table.step_rad, True,
        _fast.ATAN_COEF, _fast._PAD, h.ab_max_angle, h.cd_max_angle, L, stats, idx)
    return L, stats, idx, V, A


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kernel_matches_numpy_reference(hexapod, table, seed):
    datum = Datum.of(hexapod, (0.01, -0.02, -0.375, 0.02, 0.0, 0.1))
    payload = Payload(16.67, (0.01, 0.0, -0.37), ((0.7, 0.01, 0.0), (0.01, 0.6, 0.0), (0.0, 0.0, 0.1)))
    t, P = _random_motion(seed)
    ext = np.random.default_rng(seed).normal(0, 20.0, P.shape)
    L, stats, idx, V, A = _kernel(hexapod, datum, t, P, payload, table, ext)
    Vr, Ar = pose_derivatives(t, P)
    np.testing.assert_allclose(V, Vr, atol=1e-9)
    np.testing.assert_allclose(A, Ar, atol=1e-6)
    ref = motion_arrays(datum, P, Vr, Ar, loads=platform_loads(datum, payload), external_wrench=ext,
                        clearance_table=table, precondition=home_precondition(datum))
    n = P.shape[0]
    rows = np.arange(n)
    np.testing.assert_allclose(L, ref["lengths"], atol=1e-12)
    np.testing.assert_allclose(stats[:, 0], ref["lengths"].max(1), atol=1e-12)
    np.testing.assert_allclose(stats[:, 1], ref["lengths"].min(1), atol=1e-12)
    F = np.abs(ref["force"])
    np.testing.assert_allclose(stats[:, 2], F.max(1), rtol=1e-9, atol=1e-8)
    assert (idx[:, 2] == F.argmax(1)).mean() > 0.999
    for col, key, lim in ((3, "ab", hexapod.ab_max_angle), (4, "cd", hexapod.cd_max_angle)):
        util = (np.abs(ref[key]) / lim).reshape(n, 12)
        # the kernel's angles are padded upwards by its series error, never below the exact angle
        assert (stats[:, col] >= util.max(1) - 1e-15).all()
        np.testing.assert_allclose(stats[:, col], util.max(1), atol=1e-7)
        np.testing.assert_allclose(stats[:, col + 3], np.abs(ref[key]).reshape(n, 12)[rows, idx[:, col]], atol=1e-7)
    np.testing.assert_allclose(stats[:, 5], ref["clearance"].min(1), atol=1e-8)


def test_atan_series_error_is_small_and_conservative():
    assert 0 < _fast.ATAN_ERROR < 1e-7
    assert _fast._PAD > _fast.ATAN_ERROR


def test_rate_extremes_match_gradients(hexapod):
    datum = Datum.of(hexapod)
    t, P = _random_motion(5, n=800, rate=250.0)
    L = motion_arrays(datum, P, np.zeros_like(P), np.zeros_like(P))["lengths"]
    for times in (t, np.sort(t + np.random.default_rng(4).uniform(0, 1e-3, t.size))):  # uniform, then uneven
        W = _fast._stencil(times, 2)
        out, idx = np.empty((t.size, 3)), np.zeros((t.size, 3), dtype=np.int64)
        _fast.rate_extremes(W, L, 2, out, idx)
        v, a = pose_derivatives(times, L)
        np.testing.assert_allclose(out[:, 0], np.abs(v).max(1), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(out[:, 1], np.abs(a).max(1), rtol=1e-7, atol=1e-9)
        step = np.abs(np.diff(L, axis=0)).max(1)
        np.testing.assert_allclose(out[1:, 2], step, atol=1e-15)
        assert out[0, 2] == 0.0
