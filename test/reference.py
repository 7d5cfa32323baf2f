"""Independent reference maths for the tests of the numpy core (imported as ``import reference`` or reached through
the ``ref`` fixture of conftest.py).

Everything here recomputes what the code under test computes, by another route: rotations from elementary matrices
(eq. 5 written out), leg vectors in the base frame straight from the configured joint positions, the paper's U-joint
construction, time derivatives by finite differences of a continuous trajectory, eqs. 7-8 assembled by hand and solved
with LAPACK. Nothing here imports hexapod_ros: a reference that shared the code under test would prove nothing.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

G0 = 9.80665  # standard gravity, m/s^2
DEG = math.pi / 180.0


# ------------------------------------------------------------------------------------ reference rotations
def rx(a):
    a = np.asarray(a, dtype=float)
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def ry(a):
    a = np.asarray(a, dtype=float)
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def rz(a):
    a = np.asarray(a, dtype=float)
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def rot(rpy):
    """R = Rz(yaw) Ry(pitch) Rx(roll) from elementary rotations; rpy (..., 3) -> (..., 3, 3)."""
    rpy = np.asarray(rpy, dtype=float)
    return rz(rpy[..., 2]) @ ry(rpy[..., 1]) @ rx(rpy[..., 0])


def eq5(roll, pitch, yaw):
    """Eq. 5 of the paper written out (theta = roll, phi = pitch, Psi = yaw)."""
    st, ct = math.sin(roll), math.cos(roll)
    sp, cp = math.sin(pitch), math.cos(pitch)
    sP, cP = math.sin(yaw), math.cos(yaw)
    return np.array([
        [cP * cp, cP * st * sp - sP * ct, ct * cP * sp + sP * st],
        [sP * cp, sP * st * sp + cP * ct, sP * sp * ct - cP * st],
        [-sp, cp * st, ct * cp],
    ])


def vee(W):
    """Vector of the skew part of (..., 3, 3) matrices."""
    return 0.5 * np.stack([W[..., 2, 1] - W[..., 1, 2], W[..., 0, 2] - W[..., 2, 0], W[..., 1, 0] - W[..., 0, 1]],
                          -1)


# ----------------------------------------------------------------------------- reference leg geometry
def datum_home(h, datum_t=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Home position of a motion datum at ``datum_t`` (platform frame, no datum rotation), in base."""
    return np.array([0.0, 0.0, h.platform_home_z]) + np.asarray(datum_t, dtype=float)


def joints_in_base(h, poses, datum_t=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Platform joint centres in base (N, 6, 3) for datum poses (N, 6); datum at ``datum_t`` in platform.

    joint_i = c + x + R (p_i - t_D): the platform turns about the datum, the datum's home is c.
    """
    P = np.atleast_2d(np.asarray(poses, dtype=float))
    tD = np.asarray(datum_t, dtype=float)
    R = rot(P[:, 3:])
    rel = h.platform_joints - tD  # (6, 3)
    return datum_home(h, tD)[None, None, :] + P[:, None, :3] + np.einsum("nij,kj->nki", R, rel)


def legs_in_base(h, poses, datum_t=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Leg vectors base joint -> platform joint, (N, 6, 3)."""
    return joints_in_base(h, poses, datum_t) - h.base_joints[None]


def lengths(h, poses, datum_t=(0.0, 0.0, 0.0)) -> np.ndarray:
    return np.linalg.norm(legs_in_base(h, poses, datum_t), axis=-1)


# --------------------------------------------------------------------- reference U-joint angles (paper)
def ujoint_paper(u, n, l_dir):
    """Paper's construction for one joint: v = (l x u)/|l x u|, c = u x v; alpha = angle n -> c about u,
    beta = angle c -> l about v. Vectors (3,); returns (alpha, beta)."""
    u, n, l_dir = (np.asarray(a, dtype=float) for a in (u, n, l_dir))
    v = np.cross(l_dir, u)
    v /= np.linalg.norm(v)
    c = np.cross(u, v)
    alpha = math.atan2(np.dot(np.cross(n, c), u), np.dot(n, c))
    beta = math.atan2(np.dot(np.cross(c, l_dir), v), np.dot(c, l_dir))
    return alpha, beta


# ---------------------------------------------------------------------------------- trajectories
def mj(tau):
    """Minimum-jerk time law, written here independently of core.motion (clipped to [0, 1])."""
    tau = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    return 10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5


def s7(tau):
    """Septic (minimum-snap) time law: zero speed, acceleration and jerk at both ends (clipped to [0, 1]). Sampled
    finite differences of it are second-order accurate right up to the rest at either end."""
    tau = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    return tau ** 4 * (35 - 84 * tau + 70 * tau ** 2 - 20 * tau ** 3)


@dataclass
class Smooth:
    """A trajectory given as a continuous function of time, at rest before 0 and after ``duration``.

    ``f(t)`` maps times (M,) to poses (M, 6) for t in [0, duration] (it is evaluated at clipped times outside).
    """

    f: Callable
    duration: float
    rate: float

    @property
    def times(self) -> np.ndarray:
        n = int(round(self.duration * self.rate))
        return np.arange(n + 1) / self.rate

    def poses(self, t=None) -> np.ndarray:
        t = self.times if t is None else np.asarray(t, dtype=float)
        return self.f(np.clip(t, 0.0, self.duration))


def move(amplitude, duration, rate, hold=0.0, law=mj, start=None) -> Smooth:
    """Move from ``start`` (default home) to ``amplitude`` (6,) with time law ``law`` (minimum jerk), then ``hold`` s
    at rest there."""
    A = np.asarray(amplitude, dtype=float)
    S = np.zeros(6) if start is None else np.asarray(start, dtype=float)
    return Smooth(lambda t: S[None] + law(t / duration)[:, None] * (A - S)[None], duration + hold, rate)


def bump(amplitude, duration, rate, law=mj) -> Smooth:
    """Out to ``amplitude`` and back, ``law`` each way; the peak is at duration / 2."""
    A = np.asarray(amplitude, dtype=float)
    return Smooth(lambda t: law(1.0 - np.abs(2.0 * t / duration - 1.0))[:, None] * A[None], duration, rate)


def multisine(amps, freqs, phases, duration, rate, ramp, law=s7) -> Smooth:
    """Sum of sines per DOF (amps (K, 6), freqs (K,), phases (K, 6)), faded in and out by ``law`` ramps."""
    amps, freqs, phases = (np.asarray(a, dtype=float) for a in (amps, freqs, phases))

    def f(t):
        w = law(t / ramp) * law((duration - t) / ramp)
        s = np.sin(2 * np.pi * freqs[None, :, None] * t[:, None, None] + phases[None])  # (M, K, 6)
        return w[:, None] * np.einsum("mkj,kj->mj", s, amps)

    return Smooth(f, duration, rate)


H_FD = 1e-4  # s, step of the finite differences in time


def length_rates(h, traj: Smooth, datum_t=(0.0, 0.0, 0.0), t=None):
    """Actuator speed and acceleration (N, 6) by central differences of the lengths of the continuous trajectory."""
    t = traj.times if t is None else t
    Lm, L0, Lp = (lengths(h, traj.poses(t + d), datum_t) for d in (-H_FD, 0.0, H_FD))
    return (Lp - Lm) / (2 * H_FD), (Lp - 2 * L0 + Lm) / H_FD ** 2


def omega_fd(traj: Smooth, t, h=H_FD):
    """Angular velocity (M, 3) in base axes from omega^ = dR/dt R^T, by central differences of rotation matrices."""
    Rm, R0, Rp = (rot(traj.poses(t + d)[:, 3:]) for d in (-h, 0.0, h))
    return vee((Rp - Rm) / (2 * h) @ np.swapaxes(R0, -1, -2))


def leg_force_system(h, poses, datum_t=(0.0, 0.0, 0.0)):
    """T_L of eq. 8 per pose, (N, 6, 6), columns [l_hat_i; r_i x l_hat_i], r_i from the datum to joint i."""
    P = np.atleast_2d(np.asarray(poses, dtype=float))
    J = joints_in_base(h, P, datum_t)
    legs = J - h.base_joints[None]
    lhat = legs / np.linalg.norm(legs, axis=-1, keepdims=True)
    datum_pos = datum_home(h, datum_t)[None, :] + P[:, :3]
    r = J - datum_pos[:, None, :]
    T = np.concatenate([lhat, np.cross(r, lhat)], axis=-1)  # (N, 6 legs, 6 rows)
    return np.swapaxes(T, 1, 2), lhat


def bodies_of(h, payload=None):
    """[(mass, cg in platform, inertia at cg in platform axes)] of the platform and an optional Payload."""
    out = [(h.platform_mass, np.asarray(h.platform_cg, float), np.asarray(h.platform_inertia, float))]
    if payload is not None:
        out.append((payload.mass, np.asarray(payload.cg_in_platform, float),
                    np.asarray(payload.inertia_at_cg, float)))
    return out


def rigid_loads(h, traj: Smooth, bodies, datum_t=(0.0, 0.0, 0.0), t=None, gravity=G0):
    """Wrench (N, 6) about the datum, base axes, that the bodies put on the platform: m (g - a_cg) and
    (c - datum) x m (g - a_cg) - dH/dt, with a_cg and dH/dt by finite differences of the cg path and of
    H = R I R^T omega along the continuous trajectory."""
    t = traj.times if t is None else t
    tD = np.asarray(datum_t, dtype=float)
    g = np.array([0.0, 0.0, -gravity])
    c0 = datum_home(h, tD)

    def cg_pos(tt, cg):
        P = traj.poses(tt)
        return c0[None] + P[:, :3] + rot(P[:, 3:]) @ (cg - tD)

    def ang_mom(tt, inertia):
        R = rot(traj.poses(tt)[:, 3:])
        return np.einsum("nij,njk,nlk,nl->ni", R, np.broadcast_to(inertia, R.shape), R, omega_fd(traj, tt, 1e-5))

    datum_pos = c0[None] + traj.poses(t)[:, :3]
    out = np.zeros((t.size, 6))
    for m, cg, inertia in bodies:
        xm, x0, xp = (cg_pos(t + d, cg) for d in (-H_FD, 0.0, H_FD))
        a_cg = (xp - 2 * x0 + xm) / H_FD ** 2
        f = m * (g[None] - a_cg)
        dH = (ang_mom(t + H_FD, inertia) - ang_mom(t - H_FD, inertia)) / (2 * H_FD)
        out[:, :3] += f
        out[:, 3:] += np.cross(x0 - datum_pos, f) - dH
    return out


def leg_forces(h, traj: Smooth, bodies, datum_t=(0.0, 0.0, 0.0), t=None):
    """Eq. 8 solved with LAPACK (pivoting) for every sample of the continuous trajectory, (N, 6), tension > 0."""
    t = traj.times if t is None else t
    T, _ = leg_force_system(h, traj.poses(t), datum_t)
    w = rigid_loads(h, traj, bodies, datum_t, t)
    return np.linalg.solve(T, w[..., None])[..., 0]
