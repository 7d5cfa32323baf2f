"""Quasi-static inverse dynamics of the hexapod (paper, "Dynamic Modeling", eqs. 7 and 8).

The actuators are massless; the loads are the weight and inertia of the payload and of the platform, plus any
external (e.g. hydrodynamic) wrench. With l_hat_i the unit vector of actuator i (base joint to platform joint),
r_i the platform joint relative to the load point and F_i the actuator force (positive in tension),

    F_ext = sum_i l_hat_i F_i,      M_ext = sum_i r_i x l_hat_i F_i          (eq. 7)
    T_L F = {F, M}_ext                                                     (eq. 8)

where {F, M}_ext is the load applied to the platform about the motion datum: gravity, the d'Alembert inertia
-m a_cg and -(I alpha + omega x I omega), and the external wrench. Eq. 8 is solved for F at every pose.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Payload", "GRAVITY", "rigid_body_load", "solve_leg_forces", "leg_force_matrix"]

GRAVITY = 9.80665


@dataclass(frozen=True)
class Payload:
    """A rigid body fixed to the platform: mass (kg), centre of gravity in ``platform`` (m), inertia at the cg.

    ``inertia_at_cg`` is in motion-datum axes, as the contract's set-up YAML has it.
    """

    mass: float
    cg_in_platform: tuple = (0.0, 0.0, 0.0)
    inertia_at_cg: tuple = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))

    def __post_init__(self):
        m = float(self.mass)
        cg = np.asarray(self.cg_in_platform, dtype=float)
        inertia = np.asarray(self.inertia_at_cg, dtype=float)
        if not np.isfinite(m) or m < 0:
            raise ValueError(f"payload.mass: expected a finite mass >= 0 kg, got {self.mass!r}")
        if cg.shape != (3,) or not np.isfinite(cg).all():
            raise ValueError(f"payload.cg_in_platform: expected 3 finite numbers, got {self.cg_in_platform!r}")
        if inertia.shape != (3, 3) or not np.isfinite(inertia).all():
            raise ValueError(f"payload.inertia_at_cg: expected a finite 3 x 3 matrix, got {self.inertia_at_cg!r}")
        if not np.allclose(inertia, inertia.T, atol=1e-9):
            raise ValueError("payload.inertia_at_cg: the inertia matrix must be symmetric")
        if np.linalg.eigvalsh(inertia).min() < -1e-9:
            raise ValueError("payload.inertia_at_cg: the inertia matrix must be positive semi-definite")


def rigid_body_load(mass, cg, inertia, R, omega, alpha, acc, gravity_vec):
    """Load (N, 6) that a rigid body applies to the platform about the datum: weight plus d'Alembert inertia.

    ``cg`` (3,) cg relative to the datum in datum axes, ``inertia`` (3, 3) at the cg in datum axes, ``R`` (N, 3, 3)
    the datum's rotation, ``omega``/``alpha``/``acc`` (N, 3) the datum's angular velocity, angular acceleration and
    linear acceleration, all in the datum's home axes; ``gravity_vec`` (3,) in the same axes.
    """
    r = R @ np.asarray(cg, dtype=float)  # (N, 3)
    a_cg = acc + np.cross(alpha, r) + np.cross(omega, np.cross(omega, r))
    f = mass * (np.asarray(gravity_vec)[None, :] - a_cg)
    Iw = R @ np.asarray(inertia, dtype=float) @ R.transpose(0, 2, 1)
    Iw_alpha = np.einsum("nij,nj->ni", Iw, alpha)
    Iw_omega = np.einsum("nij,nj->ni", Iw, omega)
    m = np.cross(r, f) - Iw_alpha - np.cross(omega, Iw_omega)
    return np.concatenate([f, m], axis=1)


def leg_force_matrix(lhat: np.ndarray, r: np.ndarray) -> np.ndarray:
    """T_L of eq. 8 laid out (6, 6, N): column i is [l_hat_i; r_i x l_hat_i] for every pose."""
    top = lhat.transpose(2, 1, 0)  # (3, 6, N)
    bottom = np.cross(r, lhat).transpose(2, 1, 0)
    return np.concatenate([top, bottom], axis=0)


def solve_leg_forces(T: np.ndarray, load: np.ndarray, precondition: np.ndarray | None = None,
                     min_pivot: float = 0.05) -> np.ndarray:
    """Solve eq. 8, T_L F = load, for many poses at once.

    ``T`` is (6, 6, N) as :func:`leg_force_matrix` lays it out and ``load`` (N, 6). Gaussian elimination runs on whole
    arrays of poses (a 6 x 6 LAPACK call per pose costs more than the arithmetic). ``precondition`` (6, 6), the
    inverse of T_L at home, is applied to both sides first so that the system is close to the identity and needs no
    pivoting; any pose where a pivot falls below ``min_pivot`` (in the preconditioned, near-identity system) is
    solved again with LAPACK's pivoting solver. Returns (N, 6).
    """
    A = np.array(T, dtype=float, copy=True)
    b = np.array(np.asarray(load, dtype=float).T, order="C", copy=True)  # never a view of the caller's load
    if precondition is not None:
        A = np.tensordot(precondition, A, axes=(1, 0))
        b = precondition @ b
    else:
        min_pivot = 0.0  # no scale to judge pivots by: only exact zeros are caught
    A0 = A.copy() if precondition is None else None
    n = 6
    worst = np.full(A.shape[2], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(n):
            piv = A[k, k]
            np.minimum(worst, np.abs(piv), out=worst)
            inv = 1.0 / piv
            for i in range(k + 1, n):
                f = A[i, k] * inv
                A[i, k + 1:] -= f[None, :] * A[k, k + 1:]
                b[i] -= f * b[k]
        x = np.empty_like(b)
        for k in range(n - 1, -1, -1):
            acc = b[k].copy()
            for j in range(k + 1, n):
                acc -= A[k, j] * x[j]
            x[k] = acc / A[k, k]
    bad = ~(worst > min_pivot) | ~np.isfinite(x).all(axis=0)
    if bad.any():
        idx = np.flatnonzero(bad)
        M = (np.tensordot(precondition, T[:, :, idx], axes=(1, 0)) if precondition is not None else A0[:, :, idx])
        rhs = np.asarray(load, dtype=float)[idx]
        if precondition is not None:
            rhs = rhs @ precondition.T
        x[:, idx] = np.linalg.solve(M.transpose(2, 0, 1), rhs[..., None])[..., 0].T
    return x.T
