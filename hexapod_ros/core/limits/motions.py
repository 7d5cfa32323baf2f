"""The paper's "Simulate Motions" (figure 4) in numpy: actuator lengths (eq. 6), U-joint angles, yoke clearances
and actuator forces (eqs. 7 and 8) of sampled poses, and their time derivatives.

This is the reference the compiled kernels of :mod:`hexapod_ros.core._fast` (used by the whole-trajectory check) are
tested against, and the per-pose check of the range of motion (:func:`static_constraints`).
"""
from __future__ import annotations

import numpy as np

from hexapod_ros.core.dynamics import GRAVITY, Payload, leg_force_matrix, rigid_body_load, solve_leg_forces
from hexapod_ros.core.kinematics import (Datum, _as_poses, angular_acceleration, angular_velocity,
                                         inverse_kinematics, rotation_matrix, ujoint_angles)

__all__ = ["pose_derivatives", "length_derivatives", "motion_arrays", "simulate_motions", "static_constraints",
           "platform_loads", "home_precondition"]


def pose_derivatives(times: np.ndarray, poses: np.ndarray, pad: int = 2):
    """First and second time derivatives of sampled poses, second-order finite differences.

    The trajectory is padded with ``pad`` samples at rest at each end (same spacing as the end intervals), so that
    a trajectory that starts or stops moving shows the acceleration that the platform would really need.
    """
    t = np.asarray(times, dtype=float)
    n = t.size
    if n < 2:
        return np.zeros_like(poses), np.zeros_like(poses)
    dt0, dt1 = t[1] - t[0], t[-1] - t[-2]
    tp = np.concatenate([t[0] - dt0 * np.arange(pad, 0, -1), t, t[-1] + dt1 * np.arange(1, pad + 1)])
    pp = np.concatenate([np.repeat(poses[:1], pad, 0), poses, np.repeat(poses[-1:], pad, 0)])
    v = np.gradient(pp, tp, axis=0, edge_order=2)
    a = np.gradient(v, tp, axis=0, edge_order=2)
    return v[pad:-pad], a[pad:-pad]


def _block(datum: Datum, P, V, A, loads=(), external_wrench=None, clearance_table=None, precondition=None,
           forces: bool = True):
    """The numpy reference of "Simulate Motions" for a block of N poses (paper, figure 4), built from the
    kinematics and dynamics functions; the compiled kernels of :mod:`hexapod_ros.core._fast` are tested against it.

    ``V`` and ``A`` are the poses' first and second time derivatives. Returns ``lengths`` (N, 6); ``ab``, ``cd``
    (N, 6, 2) the (alpha, beta) angles of every base and platform U-joint; ``force`` (N, 6) the actuator forces of
    eq. 8 (positive in tension); ``clearance`` (N, 12) the yoke clearances, AB joints then CD joints (only with a
    table).
    """
    L, lhat, R = inverse_kinematics(datum, P, return_vectors=True)
    ab, cd = ujoint_angles(datum, lhat, R)
    out = dict(lengths=L, ab=ab, cd=cd)
    if clearance_table is not None:
        out["clearance"] = np.concatenate([clearance_table.lookup(ab[..., 0], ab[..., 1]),
                                           clearance_table.lookup(cd[..., 0], cd[..., 1])], axis=1)
    if not forces:
        return out
    # eqs. 7-8: the load on the platform about the datum, in the datum's home axes
    wrench = np.zeros((P.shape[0], 6))
    if loads:
        w = angular_velocity(P[:, 3:], V[:, 3:])
        al = angular_acceleration(P[:, 3:], V[:, 3:], A[:, 3:])
        g = datum.M.T @ np.array([0.0, 0.0, -GRAVITY])
        for mass, cg, inertia in loads:
            wrench += rigid_body_load(mass, cg, inertia, R, w, al, A[:, :3], g)
    if external_wrench is not None:
        wrench += np.asarray(external_wrench, dtype=float)
    r = np.matmul(R, datum.s.T).transpose(0, 2, 1)  # the platform joints relative to the datum
    out["force"] = solve_leg_forces(leg_force_matrix(lhat, r), wrench, precondition)
    return out


def motion_arrays(datum: Datum, poses, pose_dot, pose_ddot, *, loads=(), external_wrench=None,
                  clearance_table=None, precondition=None):
    """Everything "Simulate Motions" computes for a block of poses (see :func:`_block`), as arrays."""
    P = _as_poses(poses)
    return _block(datum, P, np.asarray(pose_dot, float), np.asarray(pose_ddot, float), loads, external_wrench,
                  clearance_table, precondition)


def platform_loads(datum: Datum, payload: Payload | None):
    """Platform and payload as (mass, cg relative to the datum in datum axes, inertia at cg in datum axes)."""
    h = datum.hexapod
    RD = rotation_matrix(datum.datum_in_platform[3:])
    tD = datum.datum_in_platform[:3]
    out = []
    if h.platform_mass > 0:
        out.append((h.platform_mass, RD.T @ (h.platform_cg - tD), RD.T @ h.platform_inertia @ RD))
    if payload is not None and payload.mass > 0:
        out.append((payload.mass, RD.T @ (np.asarray(payload.cg_in_platform) - tD),
                    np.asarray(payload.inertia_at_cg, dtype=float)))
    return out


def home_precondition(datum: Datum) -> np.ndarray:
    z = np.zeros((1, 6))
    R = rotation_matrix(z[:, 3:])
    r = np.matmul(R, datum.s.T).transpose(0, 2, 1)
    legs = r - datum.b[None]
    lhat = legs / np.linalg.norm(legs, axis=-1, keepdims=True)
    return np.linalg.inv(leg_force_matrix(lhat, r)[:, :, 0])


def length_derivatives(times: np.ndarray, lengths: np.ndarray, pad: int = 2):
    """Actuator speeds and accelerations (N, 6) by second-order finite differences of the lengths.

    As in :func:`pose_derivatives`, the platform is at rest before the first and after the last sample.
    """
    return pose_derivatives(times, lengths, pad)


def simulate_motions(datum: Datum, times, poses, *, payload=None, external_wrench=None, clearance_table=None):
    """All per-sample arrays for a whole trajectory, for plots and tests: those of :func:`motion_arrays` plus
    ``speed`` and ``acceleration`` (N, 6) of every actuator."""
    P = _as_poses(poses)
    t = np.asarray(times, dtype=float)
    v, a = pose_derivatives(t, P)
    out = motion_arrays(datum, P, v, a, loads=platform_loads(datum, payload), external_wrench=external_wrench,
                        clearance_table=clearance_table, precondition=home_precondition(datum))
    out["speed"], out["acceleration"] = length_derivatives(t, out["lengths"])
    return out


def static_constraints(datum: Datum, poses, clearance_table=None) -> dict:
    """Per-pose booleans (N,) for the pose-only limits: ``stroke``, ``ujoint_base``, ``ujoint_platform`` and
    ``clearance`` (the last only with a table). Used for the range of motion (no speeds, no loads)."""
    P = _as_poses(poses)
    m = _block(datum, P, None, None, clearance_table=clearance_table, forces=False)
    h = datum.hexapod
    out = {
        "stroke": ((m["lengths"] >= h.actuator.min_length) & (m["lengths"] <= h.actuator.max_length)).all(1),
        "ujoint_base": (np.abs(m["ab"]) <= h.ab_max_angle).all((1, 2)),  # (N, 6, 2) against (2,)
        "ujoint_platform": (np.abs(m["cd"]) <= h.cd_max_angle).all((1, 2)),
    }
    if "clearance" in m:
        out["clearance"] = (m["clearance"] >= h.min_clearance).all(1)
    return out
