"""Wrenches between the frames of the contract, the payload's solid mass matrix and its weight as the cell sees it.

Frames (CONTRACT.md): ``load_cell`` and ``motion_datum`` are both fixed in ``platform``; a wrench ``[f, tau]`` (N,
N m) acts about a frame's origin, in that frame's axes. Moving it from frame S to frame D (both given as poses in
``platform``, the contract's ``[x, y, z, roll, pitch, yaw]`` with eq. 5's rotation):

    f_D = R_D^T R_S f_S,      tau_D = R_D^T (R_S tau_S + (t_S - t_D) x R_S f_S)

which is the 6 x 6 matrix of :func:`wrench_transform_matrix`, applied as ``W_D = W_S @ X.T``.
"""
from __future__ import annotations

import numpy as np

from hexapod_ros.contract import WRENCH_CHANNELS
from hexapod_ros.core.kinematics import rotation_matrix

__all__ = ["skew", "wrench_transform_matrix", "solid_mass_matrix", "weight_wrench", "gravity_in_body",
           "cg_about_datum", "gravity_in_datum_home", "FORCE_CHANNELS"]

#: the wrench channels (the contract's)
FORCE_CHANNELS = WRENCH_CHANNELS


def skew(v) -> np.ndarray:
    """[v]x such that skew(v) @ w == cross(v, w); v (..., 3) -> (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def wrench_transform_matrix(source_in_platform, dest_in_platform) -> np.ndarray:
    """6 x 6 X with W_dest = X @ W_source for two frames fixed in ``platform`` (see the module docstring)."""
    s = np.asarray(source_in_platform, dtype=float)
    d = np.asarray(dest_in_platform, dtype=float)
    RS, RD = rotation_matrix(s[3:]), rotation_matrix(d[3:])
    R = RD.T @ RS
    X = np.zeros((6, 6))
    X[:3, :3] = R
    X[3:, 3:] = R
    X[3:, :3] = RD.T @ skew(s[:3] - d[:3]) @ RS
    return X


def cg_about_datum(cg_in_platform, datum_in_platform) -> np.ndarray:
    """The centre of gravity relative to the motion datum, in datum axes (both given in ``platform``)."""
    d = np.asarray(datum_in_platform, dtype=float)
    return rotation_matrix(d[3:]).T @ (np.asarray(cg_in_platform, dtype=float) - d[:3])


def gravity_in_datum_home(datum_in_platform, gravity: float) -> np.ndarray:
    """Gravity (3,) in the datum's home axes (the platform's home axes are the base's; gravity is -z of base)."""
    d = np.asarray(datum_in_platform, dtype=float)
    return rotation_matrix(d[3:]).T @ np.array([0.0, 0.0, -float(gravity)])


def solid_mass_matrix(mass: float, cg_rel_datum, inertia_at_cg) -> np.ndarray:
    """The payload's 6 x 6 rigid-body mass matrix about the motion datum, in datum axes.

    With r the cg relative to the datum: f = m (a + alpha x r), tau = m r x a + (I_cg - m [r]x [r]x) alpha, i.e.
    ``[[m 1, -m [r]x], [m [r]x, I_cg - m [r]x^2]]``: the matrix that eq. 13's total mass equals for a dry body.
    """
    r = np.asarray(cg_rel_datum, dtype=float)
    S = skew(r)
    M = np.zeros((6, 6))
    M[:3, :3] = mass * np.eye(3)
    M[:3, 3:] = -mass * S
    M[3:, :3] = mass * S
    M[3:, 3:] = np.asarray(inertia_at_cg, dtype=float) - mass * S @ S
    return M


def weight_wrench(mass: float, cg_rel_datum, R, gravity_home) -> np.ndarray:
    """Wrench (N, 6) the payload's weight exerts on it, about the datum, in the datum's current axes.

    ``R`` (N, 3, 3): the datum's rotation relative to its home axes; ``gravity_home`` (3,): gravity in the datum's
    home axes. The load cell carries the opposite of this (plus inertia); the contract's identification removes
    its change from the tare "as it rotates with the load cell".
    """
    g_body = np.einsum("nji,j->ni", np.asarray(R, dtype=float), np.asarray(gravity_home, dtype=float))  # R^T g
    f = mass * g_body
    tau = np.cross(np.asarray(cg_rel_datum, dtype=float)[None, :], f)
    return np.concatenate([f, tau], axis=1)


def gravity_in_body(rpy, gravity_home) -> np.ndarray:
    """R^T g (N, 3): gravity in the datum's current axes for Euler angles ``rpy`` (N, 3) of eq. 5.

    For a vertical ``gravity_home`` only R's third row is needed, R^T (0, 0, g) = g (-sin p, cos p sin r,
    cos p cos r), which spares building N rotation matrices."""
    rpy = np.asarray(rpy, dtype=float)
    g = np.asarray(gravity_home, dtype=float)
    if g[0] == 0.0 and g[1] == 0.0:
        r, p = rpy[:, 0], rpy[:, 1]
        cp = np.cos(p)
        return g[2] * np.stack([-np.sin(p), cp * np.sin(r), cp * np.cos(r)], axis=1)
    return np.einsum("nji,j->ni", rotation_matrix(rpy), g)
