"""Hexapod kinematics: eq. 5 (rotation), eq. 6 (inverse kinematics), forward kinematics, rates, U-joint angles.

All functions take arrays of N poses ``[x, y, z, roll, pitch, yaw]`` of the motion datum relative to its home
(metres, radians; the paper's eq. 3) and are vectorised over N. The motion datum (the paper's ``p_CM`` point, e.g. a
payload's centre of gravity 37.5 cm below the platform) is fixed in ``platform``; :class:`Datum` precomputes the
joint positions in the datum's home frame once, so that eq. 6 becomes

    l_i = R(eta) s_i + x - b'_i,

with ``s_i`` the platform joint relative to the datum (datum axes) and ``b'_i`` the base joint in the datum's home
frame. Lengths, directions and joint angles do not depend on the frame they are computed in.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hexapod_ros.core.geometry import Hexapod

__all__ = ["rotation_matrix", "pose_matrix", "Datum", "inverse_kinematics", "forward_kinematics",
           "euler_rate_matrix", "angular_velocity", "angular_acceleration", "actuator_rates", "ujoint_angles",
           "KinematicsError"]


class KinematicsError(ValueError):
    """Poses or lengths that cannot be used: wrong shape, NaN or infinite values, an unreachable pose."""


def _as_poses(poses, name: str = "poses") -> np.ndarray:
    try:
        arr = np.asarray(poses, dtype=float)
    except (TypeError, ValueError) as exc:
        raise KinematicsError(f"{name}: expected shape (N, 6) [x y z roll pitch yaw] of numbers ({exc})") from None
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 6:
        raise KinematicsError(f"{name}: expected shape (N, 6) [x y z roll pitch yaw], got {np.shape(poses)}")
    bad = ~np.isfinite(arr)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise KinematicsError(f"{name}: sample {i} has a non-finite {('x','y','z','roll','pitch','yaw')[j]} "
                              f"({arr[i, j]}); {int(bad.any(axis=1).sum())} sample(s) affected")
    return arr


def rotation_matrix(rpy) -> np.ndarray:
    """Eq. 5: R_B/P = Rz(yaw) Ry(pitch) Rx(roll), for angles of shape (..., 3); returns (..., 3, 3)."""
    rpy = np.asarray(rpy, dtype=float)
    cr, cp, cy = np.cos(rpy[..., 0]), np.cos(rpy[..., 1]), np.cos(rpy[..., 2])
    sr, sp, sy = np.sin(rpy[..., 0]), np.sin(rpy[..., 1]), np.sin(rpy[..., 2])
    R = np.empty(rpy.shape[:-1] + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sr * sp - sy * cr
    R[..., 0, 2] = cr * cy * sp + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sr * sp + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cr * cp
    return R


def pose_matrix(pose) -> np.ndarray:
    """Homogeneous 4 x 4 transform(s) of pose(s) ``[x, y, z, roll, pitch, yaw]``: shape (..., 4, 4)."""
    pose = np.asarray(pose, dtype=float)
    T = np.zeros(pose.shape[:-1] + (4, 4))
    T[..., :3, :3] = rotation_matrix(pose[..., 3:])
    T[..., :3, 3] = pose[..., :3]
    T[..., 3, 3] = 1.0
    return T


def matrix_to_pose(T) -> np.ndarray:
    """Inverse of :func:`pose_matrix` (pitch in [-pi/2, pi/2])."""
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    pitch = np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.concatenate([T[..., :3, 3], np.stack([roll, pitch, yaw], axis=-1)], axis=-1)


@dataclass(frozen=True)
class Datum:
    """The joints of a hexapod expressed about a motion datum (the paper's movable ``p_CM``).

    ``datum_in_platform`` is the datum's pose in ``platform`` (e.g. ``[0, 0, -0.375, 0, 0, 0]`` for the paper's
    cylinder). ``s`` (6, 3): platform joints relative to the datum, datum axes; ``b`` (6, 3): base joints in the
    datum's home frame; ``ab_axis``/``ab_normal`` in the datum's home frame; ``cd_axis``/``cd_normal`` in datum axes
    (they turn with the platform).
    """

    hexapod: Hexapod
    datum_in_platform: np.ndarray
    s: np.ndarray
    b: np.ndarray
    M: np.ndarray  # rotation datum-home frame -> base
    c: np.ndarray  # datum home position in base
    ab_axis: np.ndarray
    ab_normal: np.ndarray
    cd_axis: np.ndarray
    cd_normal: np.ndarray

    @classmethod
    def of(cls, hexapod: Hexapod, datum_in_platform=(0, 0, 0, 0, 0, 0)) -> "Datum":
        d = _as_poses(datum_in_platform, "datum_in_platform")[0]
        RD = rotation_matrix(d[3:])
        tD = d[:3]
        RH = np.eye(3)
        tH = np.array([0.0, 0.0, hexapod.platform_home_z])
        M = RH @ RD
        c = tH + RH @ tD
        return cls(
            hexapod=hexapod,
            datum_in_platform=d,
            s=(hexapod.platform_joints - tD) @ RD,  # rows: RD^T (p_i - tD)
            b=(hexapod.base_joints - c) @ M,  # rows: M^T (b_i - c)
            M=M,
            c=c,
            ab_axis=hexapod.ab_axis @ M,
            ab_normal=hexapod.ab_normal @ M,
            cd_axis=hexapod.cd_axis @ RD,
            cd_normal=hexapod.cd_normal @ RD,
        )

    def platform_pose_in_base(self, poses) -> np.ndarray:
        """4 x 4 transforms of the platform in ``base`` for datum poses (N, 6)."""
        P = pose_matrix(_as_poses(poses))
        H = pose_matrix(self.hexapod.home_pose_in_base)
        D = pose_matrix(self.datum_in_platform)
        return H @ D @ P @ np.linalg.inv(D)


def _legs(datum: Datum, poses: np.ndarray, R: np.ndarray | None = None):
    """Leg vectors (N, 6, 3) of eq. 6 in the datum's home frame, and the rotations (N, 3, 3)."""
    if R is None:
        R = rotation_matrix(poses[:, 3:])
    legs = np.matmul(R, datum.s.T).transpose(0, 2, 1)  # R s_i
    legs += poses[:, None, :3]
    legs -= datum.b[None]
    return legs, R


def inverse_kinematics(datum: Datum, poses, return_vectors: bool = False):
    """Eq. 6: actuator lengths (N, 6) for datum poses (N, 6); optionally the unit vectors l_hat (N, 6, 3) too."""
    poses = _as_poses(poses)
    legs, R = _legs(datum, poses)
    lengths = np.sqrt(np.einsum("nij,nij->ni", legs, legs))
    if return_vectors:
        return lengths, legs / lengths[..., None], R
    return lengths


def _rotation_partials(rpy: np.ndarray):
    """dR/droll, dR/dpitch, dR/dyaw of eq. 5, each (N, 3, 3)."""
    n = rpy.shape[0]
    cr, cp, cy = np.cos(rpy[:, 0]), np.cos(rpy[:, 1]), np.cos(rpy[:, 2])
    sr, sp, sy = np.sin(rpy[:, 0]), np.sin(rpy[:, 1]), np.sin(rpy[:, 2])
    z, o = np.zeros(n), np.ones(n)

    def m(*rows):
        return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)

    Rx = m((o, z, z), (z, cr, -sr), (z, sr, cr))
    Ry = m((cp, z, sp), (z, o, z), (-sp, z, cp))
    Rz = m((cy, -sy, z), (sy, cy, z), (z, z, o))
    dRx = m((z, z, z), (z, -sr, -cr), (z, cr, -sr))
    dRy = m((-sp, z, cp), (z, z, z), (-cp, z, -sp))
    dRz = m((-sy, -cy, z), (cy, -sy, z), (z, z, z))
    return Rz @ Ry @ dRx, Rz @ dRy @ Rx, dRz @ Ry @ Rx


def pose_jacobian(datum: Datum, poses) -> np.ndarray:
    """d l / d pose, (N, 6, 6): row i is the derivative of actuator i's length by x, y, z, roll, pitch, yaw."""
    poses = _as_poses(poses)
    lengths, lhat, R = inverse_kinematics(datum, poses, return_vectors=True)
    J = np.empty(poses.shape[:1] + (6, 6))
    J[:, :, :3] = lhat
    for k, dR in enumerate(_rotation_partials(poses[:, 3:])):
        dp = np.matmul(dR, datum.s.T).transpose(0, 2, 1)  # d(R s_i)/d angle_k
        J[:, :, 3 + k] = np.einsum("nij,nij->ni", lhat, dp)
    return J


def forward_kinematics(datum: Datum, lengths, initial=None, tol: float = 1e-12, max_iter: int = 30):
    """Datum poses (N, 6) from actuator lengths (N, 6) by Newton iteration on eq. 6.

    Starts from ``initial`` (default: home) and stops when every length residual is below ``tol`` (m). Raises
    :class:`KinematicsError` naming the samples that did not converge (lengths no pose of the hexapod has).
    """
    L = np.asarray(lengths, dtype=float)
    if L.ndim == 1:
        L = L[None]
    if L.ndim != 2 or L.shape[1] != 6:
        raise KinematicsError(f"lengths: expected shape (N, 6), got {np.shape(lengths)}")
    if not np.isfinite(L).all():
        raise KinematicsError(f"lengths: {int((~np.isfinite(L)).any(axis=1).sum())} sample(s) are not finite")
    x = np.zeros((L.shape[0], 6)) if initial is None else _as_poses(initial, "initial").copy()
    if x.shape[0] == 1 and L.shape[0] > 1:
        x = np.repeat(x, L.shape[0], axis=0)
    active = np.arange(L.shape[0])
    for _ in range(max_iter):
        r = inverse_kinematics(datum, x[active]) - L[active]
        done = np.abs(r).max(axis=1) < tol
        active, r = active[~done], r[~done]
        if active.size == 0:
            return x
        J = pose_jacobian(datum, x[active])
        try:
            step = np.linalg.solve(J, r[..., None])[..., 0]
        except np.linalg.LinAlgError:
            raise KinematicsError("forward kinematics met a singular pose (actuator directions that cannot "
                                  "resolve the pose); the lengths or the initial pose are not usable") from None
        x[active] -= step
    bad = active[:5].tolist()
    raise KinematicsError(f"forward kinematics did not converge for {active.size} sample(s) (first: {bad}); "
                          "the lengths may not belong to any reachable pose")


def euler_rate_matrix(rpy) -> np.ndarray:
    """E(eta) with omega = E(eta) d(eta)/dt for eq. 5's angles, omega in the datum's home (fixed) axes: (N, 3, 3)."""
    rpy = np.atleast_2d(np.asarray(rpy, dtype=float))
    cp, cy = np.cos(rpy[:, 1]), np.cos(rpy[:, 2])
    sp, sy = np.sin(rpy[:, 1]), np.sin(rpy[:, 2])
    E = np.zeros(rpy.shape[:1] + (3, 3))
    # omega = Rz Ry e_x * droll + Rz e_y * dpitch + e_z * dyaw
    E[:, 0, 0], E[:, 1, 0], E[:, 2, 0] = cy * cp, sy * cp, -sp
    E[:, 0, 1], E[:, 1, 1] = -sy, cy
    E[:, 2, 2] = 1.0
    return E


def angular_velocity(rpy, rpy_dot) -> np.ndarray:
    """omega (N, 3) from Euler angles and their rates, in the fixed (datum home) axes."""
    return np.einsum("nij,nj->ni", euler_rate_matrix(rpy), np.atleast_2d(rpy_dot))


def angular_acceleration(rpy, rpy_dot, rpy_ddot) -> np.ndarray:
    """alpha = E eta_ddot + dE/dt eta_dot, (N, 3), fixed axes."""
    rpy, rd, rdd = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (rpy, rpy_dot, rpy_ddot))
    cp, cy = np.cos(rpy[:, 1]), np.cos(rpy[:, 2])
    sp, sy = np.sin(rpy[:, 1]), np.sin(rpy[:, 2])
    pd, yd = rd[:, 1], rd[:, 2]
    dE = np.zeros(rpy.shape[:1] + (3, 3))
    dE[:, 0, 0] = -sy * yd * cp - cy * sp * pd
    dE[:, 1, 0] = cy * yd * cp - sy * sp * pd
    dE[:, 2, 0] = -cp * pd
    dE[:, 0, 1] = -cy * yd
    dE[:, 1, 1] = -sy * yd
    return (np.einsum("nij,nj->ni", euler_rate_matrix(rpy), rdd) + np.einsum("nij,nj->ni", dE, rd))


def actuator_rates(datum: Datum, poses, pose_dot, pose_ddot):
    """Actuator lengths, speeds and accelerations (each (N, 6)) from the pose and its first two time derivatives.

    With r_i = R s_i the joint relative to the datum and q_i its velocity v + omega x r_i,
    dl_i/dt = l_hat_i . q_i and d2l_i/dt2 = l_hat_i . a_i + (|q_i|^2 - (l_hat_i . q_i)^2) / l_i,
    a_i = a + alpha x r_i + omega x (omega x r_i).
    """
    poses = _as_poses(poses)
    pd = _as_poses(pose_dot, "pose_dot")
    pdd = _as_poses(pose_ddot, "pose_ddot")
    if pd.shape != poses.shape or pdd.shape != poses.shape:
        raise KinematicsError(f"pose_dot {pd.shape} and pose_ddot {pdd.shape} must have the shape of the poses "
                              f"{poses.shape}")
    legs, R = _legs(datum, poses)
    lengths = np.sqrt(np.einsum("nij,nij->ni", legs, legs))
    lhat = legs / lengths[..., None]
    r = np.matmul(R, datum.s.T).transpose(0, 2, 1)
    w = angular_velocity(poses[:, 3:], pd[:, 3:])
    al = angular_acceleration(poses[:, 3:], pd[:, 3:], pdd[:, 3:])
    q = pd[:, None, :3] + np.cross(w[:, None, :], r)
    a = pdd[:, None, :3] + np.cross(al[:, None, :], r) + np.cross(w[:, None, :], np.cross(w[:, None, :], r))
    ldot = np.einsum("nij,nij->ni", lhat, q)
    lddot = np.einsum("nij,nij->ni", lhat, a) + (np.einsum("nij,nij->ni", q, q) - ldot ** 2) / lengths
    return lengths, ldot, lddot


def ujoint_angles(datum: Datum, lhat: np.ndarray, R: np.ndarray):
    """The two angles of every U-joint (paper, "Joint Kinematics", figure 2), radians.

    For a joint with fixed first axis u, plate normal n (the neutral direction) and actuator direction l (away from
    the joint): the second axis is v = (l x u)/|l x u|, the cross's neutral direction c = u x v; the first angle
    (about u) is the angle from n to c, the second (about v) the angle from c to l: sin(beta) = l . u.

    ``lhat`` (N, 6, 3) are unit leg vectors base -> platform, ``R`` (N, 3, 3) the pose rotations. Returns
    ``(ab, cd)``, each (N, 6, 2) holding (alpha, beta) for the base (AB) and platform (CD) joints.
    """
    out = []
    for u, n, l_dir in (
        (datum.ab_axis[None], np.broadcast_to(datum.ab_normal, (1, 6, 3)), lhat),
        (np.matmul(R, datum.cd_axis.T).transpose(0, 2, 1), np.matmul(R, datum.cd_normal)[:, None, :], -lhat),
    ):
        w = np.cross(n, u)  # completes (u, w, n) to a right-handed joint frame
        lx = np.einsum("...j,...j->...", l_dir, u)
        ly = np.einsum("...j,...j->...", l_dir, w)
        lz = np.einsum("...j,...j->...", l_dir, n)
        beta = np.arcsin(np.clip(lx, -1.0, 1.0))
        alpha = np.arctan2(-ly, lz)
        out.append(np.stack([alpha, beta], axis=-1))
    return out[0], out[1]
