"""Compiled (numba) kernels of the whole-trajectory check, for trajectories of hundreds of thousands of poses.

The same equations as the numpy reference in :mod:`hexapod_ros.core.limits` (``_block``) and
:mod:`hexapod_ros.core.kinematics`, fused into one loop per pose so that nothing but the per-sample results
touches memory: eq. 5 (rotation), eq. 6 (leg vectors), the U-joint angles of both joints ("Joint Kinematics"),
the yoke clearance by bilinear interpolation of the lookup table, and eqs. 7-8 (actuator forces, a 6 x 6 solve
with partial pivoting per pose). The test suite checks these kernels against the numpy reference.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange
from numpy.polynomial import Polynomial, chebyshev

__all__ = ["check_kernel", "central_derivatives", "rate_extremes", "ATAN_ERROR"]


def _atan_series(degree: int = 8):  # the kernel evaluates exactly degree + 1 = 9 coefficients
    """Coefficients c_k of atan(x) = x * sum_k c_k x^(2k) on [0, 1] (a Chebyshev fit), and its largest error there.

    The joint angles are the kernel's costliest part with the C library's atan2/asin (24 a pose); this series
    with a range reduction costs a fraction, and its error (about 1e-8 rad) is added to every angle, so that
    the check only ever errs on the side of refusing.
    """
    s = 0.5 + 0.5 * np.cos(np.pi * (np.arange(4 * degree + 40) + 0.5) / (4 * degree + 40))
    h = np.arctan(np.sqrt(s)) / np.sqrt(s)
    cheb = chebyshev.chebfit(2.0 * s - 1.0, h, degree)
    coef = Polynomial(chebyshev.cheb2poly(cheb))(Polynomial([-1.0, 2.0])).coef
    x = np.linspace(0.0, 1.0, 100001)
    err = float(np.abs(x * np.polyval(coef[::-1], x * x) - np.arctan(x)).max())
    return np.ascontiguousarray(coef), err


ATAN_COEF, ATAN_ERROR = _atan_series()
_PAD = ATAN_ERROR * 2.0 + 1e-15  # rounding of the range reduction included


@njit(cache=True, nogil=True, fastmath=True)
def _lookup(values, inv_step, a, b):
    """Bilinear interpolation of a clearance table at (|a|, |b|), clamped to the table's edge."""
    n = values.shape[0] - 1
    ta = min(abs(a) * inv_step, float(n))
    tb = min(abs(b) * inv_step, float(n))
    i = min(int(ta), n - 1)
    j = min(int(tb), n - 1)
    fa = ta - i
    fb = tb - j
    return ((values[i, j] * (1.0 - fa) + values[i + 1, j] * fa) * (1.0 - fb)
            + (values[i, j + 1] * (1.0 - fa) + values[i + 1, j + 1] * fa) * fb)


@njit(cache=True, nogil=True)
def _solve6(T, w, x):
    """Solve T x = w (6 x 6, in place on T and w) by Gaussian elimination with partial pivoting."""
    for k in range(6):
        p = k
        best = abs(T[k, k])
        for i in range(k + 1, 6):
            if abs(T[i, k]) > best:
                best = abs(T[i, k])
                p = i
        if p != k:
            for j in range(6):
                tmp = T[k, j]
                T[k, j] = T[p, j]
                T[p, j] = tmp
            tmp = w[k]
            w[k] = w[p]
            w[p] = tmp
        inv = 1.0 / T[k, k]
        for i in range(k + 1, 6):
            f = T[i, k] * inv
            if f != 0.0:
                for j in range(k + 1, 6):
                    T[i, j] -= f * T[k, j]
                w[i] -= f * w[k]
    for k in range(5, -1, -1):
        acc = w[k]
        for j in range(k + 1, 6):
            acc -= T[k, j] * x[j]
        x[k] = acc / T[k, k]


@njit(cache=True, parallel=True, fastmath=True)
def check_kernel(P, V, A, s, b, ab_u, ab_w, ab_n, cd_u, cd_w, cd_n, load_mass, load_cg, load_inertia, g,
                 ext, has_ext, table, inv_step, has_table, coef, pad, ab_lim, cd_lim, L_out, stats, idx):
    """Per-pose kinematics, joint angles, clearance and forces of N poses, reduced per pose.

    Inputs: ``P``, ``V``, ``A`` (N, 6) poses and their time derivatives; ``s``, ``b`` (6, 3) joints about the datum
    (see :class:`~hexapod_ros.core.kinematics.Datum`); ``ab_u``/``ab_w`` (6, 3) and ``ab_n`` (3,) the base joints'
    frames in the datum's home axes, ``cd_*`` the platform joints' frames in datum axes; loads ``load_mass`` (K,),
    ``load_cg`` (K, 3), ``load_inertia`` (K, 3, 3) in datum axes; ``g`` (3,) gravity in datum home axes; ``ext``
    (N, 6) an external wrench (used when ``has_ext``); ``table`` the clearance values on a grid of ``1/inv_step``.

    ``ab_lim``/``cd_lim`` (2,) are the joints' angle limits about their first and second axes.

    Outputs: ``L_out`` (N, 6) actuator lengths; ``stats`` (N, 8) per pose: longest and shortest actuator, largest
    |force|, largest AB and CD angle utilisation (|angle| / its axis' limit), smallest clearance (inf without a
    table), and the AB and CD angles at those utilisations; ``idx`` (N, 6) which actuator or joint (2 * leg + axis
    for angles; 0-5 AB, 6-11 CD for clearance) gave each.
    """
    n = P.shape[0]
    ab_inv0, ab_inv1, cd_inv0, cd_inv1 = 1.0 / ab_lim[0], 1.0 / ab_lim[1], 1.0 / cd_lim[0], 1.0 / cd_lim[1]
    k0, k1, k2, k3, k4, k5, k6, k7, k8 = coef[0], coef[1], coef[2], coef[3], coef[4], coef[5], coef[6], coef[7], coef[8]
    nchunk = (n + 1023) // 1024
    for c in prange(nchunk):
        T = np.empty((6, 6))
        w = np.empty(6)
        F = np.empty(6)
        num = np.empty(24)
        den = np.empty(24)
        ang = np.empty(24)
        for i in range(c * 1024, min(n, (c + 1) * 1024)):
            x, y, z = P[i, 0], P[i, 1], P[i, 2]
            cr, sr = math.cos(P[i, 3]), math.sin(P[i, 3])
            cp, sp = math.cos(P[i, 4]), math.sin(P[i, 4])
            cy, sy = math.cos(P[i, 5]), math.sin(P[i, 5])
            r00 = cy * cp
            r01 = cy * sr * sp - sy * cr
            r02 = cr * cy * sp + sy * sr
            r10 = sy * cp
            r11 = sy * sr * sp + cy * cr
            r12 = sy * sp * cr - cy * sr
            r20 = -sp
            r21 = cp * sr
            r22 = cr * cp
            lmax, lmin, fmax, abmax, cdmax, cmin = -1e300, 1e300, 0.0, -1.0, -1.0, 1e300
            abang = cdang = 0.0
            ilmax = ilmin = ifmax = iab = icd = icl = 0
            for j in range(6):
                rx = r00 * s[j, 0] + r01 * s[j, 1] + r02 * s[j, 2]
                ry = r10 * s[j, 0] + r11 * s[j, 1] + r12 * s[j, 2]
                rz = r20 * s[j, 0] + r21 * s[j, 1] + r22 * s[j, 2]
                lx = rx + x - b[j, 0]
                ly = ry + y - b[j, 1]
                lz = rz + z - b[j, 2]
                L = math.sqrt(lx * lx + ly * ly + lz * lz)
                L_out[i, j] = L
                if L > lmax:
                    lmax, ilmax = L, j
                if L < lmin:
                    lmin, ilmin = L, j
                ux, uy, uz = lx / L, ly / L, lz / L
                # base (AB) joint: numerators and denominators of |alpha| = atan(|cw| / cz), |beta| = asin(|cx|)
                cx = ux * ab_u[j, 0] + uy * ab_u[j, 1] + uz * ab_u[j, 2]
                cw = ux * ab_w[j, 0] + uy * ab_w[j, 1] + uz * ab_w[j, 2]
                cz = ux * ab_n[0] + uy * ab_n[1] + uz * ab_n[2]
                num[4 * j], den[4 * j] = abs(cw), cz
                num[4 * j + 1], den[4 * j + 1] = abs(cx), math.sqrt(max(0.0, 1.0 - cx * cx))
                # platform (CD) joint: -l_hat in platform (datum) axes
                px = -(r00 * ux + r10 * uy + r20 * uz)
                py = -(r01 * ux + r11 * uy + r21 * uz)
                pz = -(r02 * ux + r12 * uy + r22 * uz)
                cx = px * cd_u[j, 0] + py * cd_u[j, 1] + pz * cd_u[j, 2]
                cw = px * cd_w[j, 0] + py * cd_w[j, 1] + pz * cd_w[j, 2]
                cz = px * cd_n[0] + py * cd_n[1] + pz * cd_n[2]
                num[4 * j + 2], den[4 * j + 2] = abs(cw), cz
                num[4 * j + 3], den[4 * j + 3] = abs(cx), math.sqrt(max(0.0, 1.0 - cx * cx))
                # column j of T_L (eq. 8): [u; r x u]
                T[0, j], T[1, j], T[2, j] = ux, uy, uz
                T[3, j] = ry * uz - rz * uy
                T[4, j] = rz * ux - rx * uz
                T[5, j] = rx * uy - ry * ux
            # all 24 joint angles at once: a branch-free loop the compiler vectorises
            for q in range(24):
                hi = max(num[q], den[q])
                lo = min(num[q], den[q])
                xr = lo / hi if hi > 0.0 else 0.0
                ss = xr * xr
                at = xr * (k0 + ss * (k1 + ss * (k2 + ss * (k3 + ss * (k4 + ss * (k5 + ss * (k6 + ss * (k7
                                                                                                  + ss * k8))))))))
                ang[q] = (at if num[q] <= den[q] else 0.5 * math.pi - at) + pad
            for q in range(24):
                if den[q] < 0.0:  # beyond 90 degrees: the C library
                    ang[q] = math.atan2(num[q], den[q]) + pad
            for j in range(6):
                a1, b1, a2, b2 = ang[4 * j], ang[4 * j + 1], ang[4 * j + 2], ang[4 * j + 3]
                # utilisation: angle over its axis' limit
                if a1 * ab_inv0 > abmax:
                    abmax, abang, iab = a1 * ab_inv0, a1, 2 * j
                if b1 * ab_inv1 > abmax:
                    abmax, abang, iab = b1 * ab_inv1, b1, 2 * j + 1
                if a2 * cd_inv0 > cdmax:
                    cdmax, cdang, icd = a2 * cd_inv0, a2, 2 * j
                if b2 * cd_inv1 > cdmax:
                    cdmax, cdang, icd = b2 * cd_inv1, b2, 2 * j + 1
                if has_table:
                    c1 = _lookup(table, inv_step, a1, b1)
                    if c1 < cmin:
                        cmin, icl = c1, j
                    c2 = _lookup(table, inv_step, a2, b2)
                    if c2 < cmin:
                        cmin, icl = c2, 6 + j
            # the load about the datum: weight and d'Alembert inertia of each body, plus the external wrench
            for k in range(6):
                w[k] = ext[i, k] if has_ext else 0.0
            if load_mass.shape[0] > 0:
                rd, pd, yd = V[i, 3], V[i, 4], V[i, 5]
                rdd, pdd, ydd = A[i, 3], A[i, 4], A[i, 5]
                wx = cy * cp * rd - sy * pd
                wy = sy * cp * rd + cy * pd
                wz = -sp * rd + yd
                ax = cy * cp * rdd - sy * pdd + (-sy * yd * cp - cy * sp * pd) * rd - cy * yd * pd
                ay = sy * cp * rdd + cy * pdd + (cy * yd * cp - sy * sp * pd) * rd - sy * yd * pd
                az = -sp * rdd + ydd - cp * pd * rd
                for q in range(load_mass.shape[0]):
                    m = load_mass[q]
                    gx, gy, gz = load_cg[q, 0], load_cg[q, 1], load_cg[q, 2]
                    cxq = r00 * gx + r01 * gy + r02 * gz
                    cyq = r10 * gx + r11 * gy + r12 * gz
                    czq = r20 * gx + r21 * gy + r22 * gz
                    # w x r
                    tx = wy * czq - wz * cyq
                    ty = wz * cxq - wx * czq
                    tz = wx * cyq - wy * cxq
                    acx = A[i, 0] + (ay * czq - az * cyq) + (wy * tz - wz * ty)
                    acy = A[i, 1] + (az * cxq - ax * czq) + (wz * tx - wx * tz)
                    acz = A[i, 2] + (ax * cyq - ay * cxq) + (wx * ty - wy * tx)
                    fx = m * (g[0] - acx)
                    fy = m * (g[1] - acy)
                    fz = m * (g[2] - acz)
                    # body axes: wb = R^T w, ab = R^T alpha
                    wbx = r00 * wx + r10 * wy + r20 * wz
                    wby = r01 * wx + r11 * wy + r21 * wz
                    wbz = r02 * wx + r12 * wy + r22 * wz
                    abx = r00 * ax + r10 * ay + r20 * az
                    aby = r01 * ax + r11 * ay + r21 * az
                    abz = r02 * ax + r12 * ay + r22 * az
                    I = load_inertia[q]
                    iwx = I[0, 0] * wbx + I[0, 1] * wby + I[0, 2] * wbz
                    iwy = I[1, 0] * wbx + I[1, 1] * wby + I[1, 2] * wbz
                    iwz = I[2, 0] * wbx + I[2, 1] * wby + I[2, 2] * wbz
                    mbx = I[0, 0] * abx + I[0, 1] * aby + I[0, 2] * abz + (wby * iwz - wbz * iwy)
                    mby = I[1, 0] * abx + I[1, 1] * aby + I[1, 2] * abz + (wbz * iwx - wbx * iwz)
                    mbz = I[2, 0] * abx + I[2, 1] * aby + I[2, 2] * abz + (wbx * iwy - wby * iwx)
                    w[0] += fx
                    w[1] += fy
                    w[2] += fz
                    w[3] += (cyq * fz - czq * fy) - (r00 * mbx + r01 * mby + r02 * mbz)
                    w[4] += (czq * fx - cxq * fz) - (r10 * mbx + r11 * mby + r12 * mbz)
                    w[5] += (cxq * fy - cyq * fx) - (r20 * mbx + r21 * mby + r22 * mbz)
            _solve6(T, w, F)
            for j in range(6):
                if abs(F[j]) > fmax:
                    fmax, ifmax = abs(F[j]), j
            stats[i, 0], stats[i, 1], stats[i, 2] = lmax, lmin, fmax
            stats[i, 3], stats[i, 4], stats[i, 5] = abmax, cdmax, cmin if has_table else np.inf
            stats[i, 6], stats[i, 7] = abang, cdang
            idx[i, 0], idx[i, 1], idx[i, 2] = ilmax, ilmin, ifmax
            idx[i, 3], idx[i, 4], idx[i, 5] = iab, icd, icl


@njit(cache=True)
def _stencil(t, pad):
    """Weights (3, N + 2 pad) of the second-order central difference (``numpy.gradient``'s interior formula
    for uneven spacing) on ``t`` extended by ``pad`` samples at each end at the end intervals."""
    n = t.shape[0]
    m = n + 2 * pad
    tp = np.empty(m)
    for k in range(pad):
        tp[k] = t[0] - (t[1] - t[0]) * (pad - k)
        tp[n + pad + k] = t[n - 1] + (t[n - 1] - t[n - 2]) * (k + 1)
    for k in range(n):
        tp[pad + k] = t[k]
    W = np.zeros((3, m))
    for k in range(1, m - 1):
        h1 = tp[k] - tp[k - 1]
        h2 = tp[k + 1] - tp[k]
        W[0, k] = -h2 / (h1 * (h1 + h2))
        W[1, k] = (h2 - h1) / (h1 * h2)
        W[2, k] = h1 / (h2 * (h1 + h2))
    return W


@njit(cache=True, parallel=True)
def _apply(W, F, pad):
    """Central first and second differences of ``F`` (N, C) with the weights of :func:`_stencil` (rest padding)."""
    n, ncol = F.shape
    D1 = np.empty((n, ncol))
    D2 = np.empty((n, ncol))
    nchunk = (n + 4095) // 4096
    for q in prange(nchunk):
        k0 = q * 4096
        k1 = min(n, k0 + 4096)
        for k in range(k0, k1):
            kp = k + pad  # index on the padded time base
            i_m2, i_m1 = max(k - 2, 0), max(k - 1, 0)
            i_p1, i_p2 = min(k + 1, n - 1), min(k + 2, n - 1)
            a0, a1, a2 = W[0, kp - 1], W[1, kp - 1], W[2, kp - 1]
            b0, b1, b2 = W[0, kp], W[1, kp], W[2, kp]
            c0, c1, c2 = W[0, kp + 1], W[1, kp + 1], W[2, kp + 1]
            for c in range(ncol):
                f0, f1, f2, f3, f4 = F[i_m2, c], F[i_m1, c], F[k, c], F[i_p1, c], F[i_p2, c]
                vm = a0 * f0 + a1 * f1 + a2 * f2
                v0 = b0 * f1 + b1 * f2 + b2 * f3
                vp = c0 * f2 + c1 * f3 + c2 * f4
                D1[k, c] = v0
                D2[k, c] = b0 * vm + b1 * v0 + b2 * vp
    return D1, D2


@njit(cache=True, parallel=True)
def rate_extremes(W, L, pad, out, idx):
    """Per sample, the fastest, the most accelerating and the most stepping actuator of lengths ``L`` (N, 6):
    ``out`` (N, 3) gets max |dl/dt|, max |d2l/dt2| and max |l_k - l_(k-1)| (0 for the first sample), ``idx``
    (N, 3) the actuators. Derivatives as in :func:`central_derivatives`, for the speed, acceleration, motor speed and
    continuity limits without (N, 6) temporaries."""
    n = L.shape[0]
    nchunk = (n + 1023) // 1024
    for c in prange(nchunk):
        k0 = c * 1024
        k1 = min(n, k0 + 1024)
        for k in range(k0, k1):
            out[k, 0] = out[k, 1] = out[k, 2] = -1.0
            kp = k + pad  # index in the padded time base
            for j in range(6):
                # v at kp-1, kp, kp+1 from lengths at kp-2 .. kp+2 (clamped: rest before and after)
                f0 = L[max(k - 2, 0), j]
                f1 = L[max(k - 1, 0), j]
                f2 = L[k, j]
                f3 = L[min(k + 1, n - 1), j]
                f4 = L[min(k + 2, n - 1), j]
                vm = W[0, kp - 1] * f0 + W[1, kp - 1] * f1 + W[2, kp - 1] * f2
                v0 = W[0, kp] * f1 + W[1, kp] * f2 + W[2, kp] * f3
                vp = W[0, kp + 1] * f2 + W[1, kp + 1] * f3 + W[2, kp + 1] * f4
                a = W[0, kp] * vm + W[1, kp] * v0 + W[2, kp] * vp
                if abs(v0) > out[k, 0]:
                    out[k, 0], idx[k, 0] = abs(v0), j
                if abs(a) > out[k, 1]:
                    out[k, 1], idx[k, 1] = abs(a), j
                st = abs(f2 - f1) if k > 0 else 0.0
                if st > out[k, 2]:
                    out[k, 2], idx[k, 2] = st, j


def central_derivatives(t, F, pad=2, stencil=None):
    """First and second time derivatives of ``F`` (N, C) sampled at ``t`` (N,): second-order central differences
    with ``pad`` (>= 2) samples at rest before and after (the platform is still before and after a trajectory).

    ``stencil`` is the output of :func:`_stencil` for ``t``, to reuse across calls. Returns (D1, D2), each (N, C).
    """
    W = _stencil(np.ascontiguousarray(t, dtype=np.float64), pad) if stencil is None else stencil
    return _apply(W, np.ascontiguousarray(F, dtype=np.float64), pad)
