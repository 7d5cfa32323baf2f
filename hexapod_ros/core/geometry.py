"""The hexapod's geometry and rated limits (paper, Methods: "Physical Design and Electronics").

A :class:`Hexapod` holds everything the kinematics, dynamics and limit checks need, in SI units and radians:
the U-joint centres of the six actuators on the base (``b_i``) and on the platform (``p_i``), the first axis of each
U-joint, the actuator, motor and U-joint ratings, the yoke dimensions for the clearance table, and the platform's
own mass. It is built from the ``hexapod`` section of ``config/hexapod.yaml`` by :func:`hexapod_from_section`.

Frames (see CONTRACT.md): ``base`` is fixed to the base, z up; ``platform`` coincides with ``base`` translated to
``platform_home_in_base`` at home. In the towing tank the hexapod hangs from its carriage, so the platform sits below
the base and ``platform_home_z`` is negative.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from hexapod_ros.io.config import ConfigError, Section, config_dir, load_yaml

__all__ = ["Actuator", "Hexapod", "hexapod_from_section", "load_hexapod", "default_hexapod", "DOFS"]

DOFS = ("x", "y", "z", "roll", "pitch", "yaw")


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


def _inertia(sec: Section, key: str) -> np.ndarray:
    inertia = np.array(sec.matrix(key, 3, 3))
    if not np.allclose(inertia, inertia.T, atol=1e-9):
        raise sec.error(key, "the inertia matrix must be symmetric")
    if np.linalg.eigvalsh(inertia).min() < -1e-9:
        raise sec.error(key, "the inertia matrix must be positive semi-definite")
    return inertia


def _axis_limits(sec: Section, key: str) -> np.ndarray:
    """[first axis, second axis] angle limits of a U-joint, degrees in the file, radians out; both in (0, 90)."""
    lim = np.array(sec.vector(key, 2))
    if not ((lim > 0) & (lim < 90)).all():
        raise sec.error(key, f"expected two angles between 0 and 90 degrees, got {lim.tolist()}")
    return np.radians(lim)


def hexapod_from_section(s: Section) -> Hexapod:
    """Build a :class:`Hexapod` from the validated ``hexapod`` section of a config file."""
    s.check_unknown(["name", "base", "platform", "platform_home_z", "actuator", "ujoint", "yoke", "clearance",
                     "trajectory"])
    base = s.section("base")
    plat = s.section("platform")
    base.check_unknown(["attachment_radius", "pair_center_deg", "pair_separation_deg", "joint_z"])
    plat.check_unknown(["attachment_radius", "pair_separation_deg", "joint_z", "mass", "cg", "inertia",
                        "thickness"])
    rb = base.number("attachment_radius", gt=0)
    rp = plat.number("attachment_radius", gt=0)
    sep_b = base.number("pair_separation_deg", gt=0, lt=120)
    sep_p = plat.number("pair_separation_deg", gt=0, lt=120)
    center = base.number("pair_center_deg", 0.0)
    # The platform pairs sit between the base pairs; leg i joins base point i to platform point i so that legs of a
    # base pair lean towards the two neighbouring platform pairs (the usual zig-zag of a CSSP Stewart platform).
    b, ab_ang = _ring(rb, center, sep_b, base.number("joint_z"), 0.0)
    p_pts, p_ang = _ring(rp, center, sep_p, plat.number("joint_z"), 60.0)
    order = [5, 0, 1, 2, 3, 4]  # platform point joined to base point i
    p = p_pts[order]
    p_ang = p_ang[order]
    home_z = s.number("platform_home_z")
    if abs(home_z + p[0, 2] - b[0, 2]) < 1e-3:
        raise s.error("platform_home_z", "puts the platform joints in the plane of the base joints")

    act = s.section("actuator")
    act.check_unknown(["model", "retracted_length", "stroke", "stroke_margin", "max_speed", "max_acceleration",
                       "max_thrust", "screw_lead", "max_motor_rpm", "encoder_counts_per_rev"])
    stroke = act.number("stroke", gt=0)
    actuator = Actuator(
        retracted_length=act.number("retracted_length", gt=0),
        stroke=stroke,
        stroke_margin=act.number("stroke_margin", ge=0, lt=stroke / 2),
        max_speed=act.number("max_speed", gt=0),
        max_acceleration=act.number("max_acceleration", gt=0),
        max_thrust=act.number("max_thrust", gt=0),
        screw_lead=act.number("screw_lead", gt=0),
        max_motor_rpm=act.number("max_motor_rpm", gt=0),
        encoder_counts_per_rev=act.integer("encoder_counts_per_rev", ge=1),
    )
    uj = s.section("ujoint")
    uj.check_unknown(["first_axis_angle_to_edge_deg", "base_max_angle_deg", "platform_max_angle_deg"])
    to_edge = np.radians(uj.number("first_axis_angle_to_edge_deg", ge=-90, le=90))
    cl = s.section("clearance")
    cl.check_unknown(["min_clearance", "table_step_deg"])
    tr = s.section("trajectory")
    tr.check_unknown(["min_sample_rate", "max_step", "start_tolerance"])
    yoke = s.section("yoke")
    from hexapod_ros.core.clearance import YokeGeometry  # local: clearance imports fcl

    try:
        yoke_dims = YokeGeometry.from_mapping(yoke.data, where=f"{s.where}: {s.prefix}.yoke").as_dict()
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc

    side_ab = np.sign(home_z + p[0, 2] - b[0, 2])  # +1: platform above the base joints
    return Hexapod(
        base_joints=b,
        platform_joints=p,
        ab_axis=_first_axes(ab_ang, to_edge),
        cd_axis=_first_axes(p_ang, to_edge),
        ab_normal=np.array([0.0, 0.0, side_ab]),
        cd_normal=np.array([0.0, 0.0, -side_ab]),
        platform_home_z=home_z,
        actuator=actuator,
        ab_max_angle=_axis_limits(uj, "base_max_angle_deg"),
        cd_max_angle=_axis_limits(uj, "platform_max_angle_deg"),
        yoke=yoke_dims,
        min_clearance=cl.number("min_clearance", ge=0),
        clearance_step_deg=cl.number("table_step_deg", gt=0, le=5),
        platform_mass=plat.number("mass", ge=0),
        platform_cg=np.array(plat.vector("cg", 3)),
        platform_inertia=_inertia(plat, "inertia"),
        min_sample_rate=tr.number("min_sample_rate", gt=0),
        max_step=tr.number("max_step", gt=0),
        start_tolerance=tr.number("start_tolerance", gt=0),
        source=dict(s.data),
    )


def load_hexapod(path: str | Path | None = None) -> Hexapod:
    """Load the hexapod from a YAML file (default: ``config/hexapod.yaml``), validated, errors naming file and key."""
    path = Path(path) if path is not None else config_dir() / "hexapod.yaml"
    top = load_yaml(path)
    section = top.section("hexapod")
    try:
        return hexapod_from_section(section)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:  # pragma: no cover - a guard for the unexpected
        raise ConfigError(f"{path}: hexapod: {exc}") from exc


_DEFAULT: Hexapod | None = None


def default_hexapod() -> Hexapod:
    """The hexapod of ``config/hexapod.yaml``, loaded once."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = load_hexapod()
    return _DEFAULT
