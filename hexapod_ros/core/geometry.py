"""The hexapod's geometry and rated limits (paper, Methods: "Physical Design and Electronics").

A :class:`Hexapod` holds everything the kinematics, dynamics and limit checks need, in SI units and radians:
the U-joint centres of the six actuators on the base (``b_i``) and on the platform (``p_i``), the first axis of each
U-joint, the actuator, motor and U-joint ratings, the yoke dimensions for the clearance table, and the platform's
own mass. It is built from the ``hexapod`` section of ``config/hexapod.yaml`` by
:func:`hexapod_ros.io.hexapod_file.hexapod_from_section` (:func:`~hexapod_ros.io.hexapod_file.load_hexapod`) with the
joint layout of :func:`joint_layout`.

Frames (see CONTRACT.md): ``base`` is fixed to the base, z up; ``platform`` coincides with ``base`` translated to
``platform_home_in_base`` at home. In the towing tank the hexapod hangs from its carriage, so the platform sits below
the base and ``platform_home_z`` is negative.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from typing import Any, Mapping, NamedTuple

import numpy as np


__all__ = ["Actuator", "Hexapod", "JointLayout", "joint_layout", "plate_normals", "check_inertia",
           "ujoint_angle_limits"]


@dataclass(frozen=True)
class Actuator:
    """One linear actuator (Tolomatic ERD20 in the paper) with its motor and encoder."""

    retracted_length: float  # m, U-joint centre to U-joint centre, fully retracted
    stroke: float  # m
    stroke_margin: float  # m kept free at each end (the limit switches sit there)
    max_speed: float  # m/s
    max_acceleration: float  # m/s^2
    max_thrust: float  # N, either sign
    screw_lead: float  # m of travel per motor revolution
    max_motor_rpm: float  # rev/min
    encoder_counts_per_rev: int

    @property
    def min_length(self) -> float:
        """Shortest allowed length: retracted length plus the margin."""
        return self.retracted_length + self.stroke_margin

    @property
    def max_length(self) -> float:
        """Longest allowed length: extended length minus the margin."""
        return self.retracted_length + self.stroke - self.stroke_margin

    @property
    def counts_per_metre(self) -> float:
        return self.encoder_counts_per_rev / self.screw_lead


@dataclass(frozen=True)
class Hexapod:
    """Geometry and limits of a 6-UPU hexapod.

    Arrays: ``base_joints`` (6, 3) AB joint centres in ``base``; ``platform_joints`` (6, 3) CD joint centres in
    ``platform``; ``ab_axis`` (6, 3) first (fixed) axis of each AB joint in ``base``; ``cd_axis`` (6, 3) first axis of
    each CD joint in ``platform``; ``ab_normal`` / ``cd_normal`` (3,) the plate normals pointing along the actuators
    (the U-joints' neutral direction, at which both joint angles are zero).
    """

    base_joints: np.ndarray
    platform_joints: np.ndarray
    ab_axis: np.ndarray
    cd_axis: np.ndarray
    ab_normal: np.ndarray
    cd_normal: np.ndarray
    platform_home_z: float
    actuator: Actuator
    ab_max_angle: np.ndarray  # (2,) rad: largest angle about the first and the second axis of a base U-joint
    cd_max_angle: np.ndarray  # (2,) rad: the same for a platform U-joint
    yoke: Mapping[str, float]
    min_clearance: float  # m, smallest allowed yoke-to-yoke distance
    clearance_step_deg: float
    platform_mass: float  # kg
    platform_cg: np.ndarray  # (3,) in platform
    platform_inertia: np.ndarray  # (3, 3) at its cg, platform axes
    min_sample_rate: float  # Hz
    max_step: float  # m, largest actuator length change between two samples
    start_tolerance: float  # m / rad: the first sample must match the starting pose this closely
    source: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @property
    def home_pose_in_base(self) -> np.ndarray:
        """``platform_home_in_base`` of the set-up: [0, 0, platform_home_z, 0, 0, 0]."""
        return np.array([0.0, 0.0, self.platform_home_z, 0.0, 0.0, 0.0])

    def digest(self) -> str:
        """sha256 of the configuration this geometry was built from (names the limits that checked a plan)."""
        return hashlib.sha256(json.dumps(self.source, sort_keys=True, default=str).encode()).hexdigest()


def _ring(radius: float, center_deg: float, separation_deg: float, z: float, offset_deg: float) -> tuple:
    """Six points on a circle in pairs: pair centres at ``center + offset + 120 k``, ``separation`` apart."""
    angles = []
    for k in range(3):
        c = center_deg + offset_deg + 120.0 * k
        angles += [c - separation_deg / 2.0, c + separation_deg / 2.0]
    a = np.radians(angles)
    pts = np.stack([radius * np.cos(a), radius * np.sin(a), np.full(6, z)], axis=1)
    return pts, a


def _first_axes(angles: np.ndarray, angle_to_edge: float) -> np.ndarray:
    """First U-joint axis of each joint: the plate edge's tangent turned by ``angle_to_edge`` in the plate plane.

    The two joints of a pair are turned in opposite senses, so the axes keep the hexapod's mirror symmetry.
    """
    tangent = np.stack([-np.sin(angles), np.cos(angles), np.zeros(6)], axis=1)
    radial = np.stack([np.cos(angles), np.sin(angles), np.zeros(6)], axis=1)
    sign = np.array([1.0, -1.0] * 3)[:, None]
    return np.cos(angle_to_edge) * tangent + sign * np.sin(angle_to_edge) * radial


class JointLayout(NamedTuple):
    """The U-joint centres and first axes of the six actuators (see :class:`Hexapod` for the frames)."""

    base_joints: np.ndarray  # (6, 3) in base
    platform_joints: np.ndarray  # (6, 3) in platform
    ab_axis: np.ndarray  # (6, 3)
    cd_axis: np.ndarray  # (6, 3)


def joint_layout(base_radius: float, platform_radius: float, pair_center_deg: float, base_separation_deg: float,
                 platform_separation_deg: float, base_z: float, platform_z: float,
                 first_axis_angle_to_edge: float) -> JointLayout:
    """The joints of a 6-UPU hexapod from its plates: pairs on two circles, the platform's turned by 60 degrees.

    The platform pairs sit between the base pairs; leg i joins base point i to platform point i so that legs of a
    base pair lean towards the two neighbouring platform pairs (the usual zig-zag of a CSSP Stewart platform).
    ``first_axis_angle_to_edge`` (rad) turns each joint's first axis from the plate edge's tangent.
    """
    b, ab_ang = _ring(base_radius, pair_center_deg, base_separation_deg, base_z, 0.0)
    p_pts, p_ang = _ring(platform_radius, pair_center_deg, platform_separation_deg, platform_z, 60.0)
    order = [5, 0, 1, 2, 3, 4]  # platform point joined to base point i
    return JointLayout(b, p_pts[order], _first_axes(ab_ang, first_axis_angle_to_edge),
                       _first_axes(p_ang[order], first_axis_angle_to_edge))


def plate_normals(base_z: float, platform_z: float, platform_home_z: float) -> tuple[np.ndarray, np.ndarray]:
    """(ab_normal, cd_normal): the plate normals pointing along the actuators at home, from the heights of the base
    joints (in base), of the platform joints (in platform) and of the platform's home (in base).

    Raises ValueError when ``platform_home_z`` puts the platform joints in the plane of the base joints.
    """
    gap = platform_home_z + platform_z - base_z
    if abs(gap) < 1e-3:
        raise ValueError("puts the platform joints in the plane of the base joints")
    side_ab = np.sign(gap)  # +1: platform above the base joints
    return np.array([0.0, 0.0, side_ab]), np.array([0.0, 0.0, -side_ab])


def check_inertia(inertia) -> np.ndarray:
    """A 3 x 3 inertia matrix as an array; ValueError unless it is symmetric and positive semi-definite."""
    inertia = np.array(inertia, dtype=float)
    if not np.allclose(inertia, inertia.T, atol=1e-9):
        raise ValueError("the inertia matrix must be symmetric")
    if np.linalg.eigvalsh(inertia).min() < -1e-9:
        raise ValueError("the inertia matrix must be positive semi-definite")
    return inertia


def ujoint_angle_limits(degrees) -> np.ndarray:
    """[first axis, second axis] angle limits of a U-joint, degrees in, radians out; ValueError unless both are in
    (0, 90)."""
    lim = np.array(degrees, dtype=float)
    if not ((lim > 0) & (lim < 90)).all():
        raise ValueError(f"expected two angles between 0 and 90 degrees, got {lim.tolist()}")
    return np.radians(lim)
