"""The hexapod's geometry and rated limits from ``config/hexapod.yaml`` (paper, Methods: "Physical Design and
Electronics").

:func:`load_hexapod` reads the file and :func:`hexapod_from_section` turns its ``hexapod`` section into a
:class:`~hexapod_ros.core.geometry.Hexapod`, every value validated, every error one line naming the file and the
dotted key (``config/hexapod.yaml: hexapod.actuator.stroke: expected a number > 0, got -0.475``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from hexapod_ros.core.clearance import YokeGeometry
from hexapod_ros.core.geometry import (Actuator, Hexapod, check_inertia, joint_layout, plate_normals,
                                       ujoint_angle_limits)
from hexapod_ros.io.config import ConfigError, Section, config_dir, load_yaml

__all__ = ["hexapod_from_section", "load_hexapod", "default_hexapod"]


def _inertia(sec: Section, key: str) -> np.ndarray:
    try:
        return check_inertia(sec.matrix(key, 3, 3))
    except ValueError as exc:
        raise sec.error(key, str(exc)) from None


def _axis_limits(sec: Section, key: str) -> np.ndarray:
    """[first axis, second axis] angle limits of a U-joint, degrees in the file, radians out; both in (0, 90)."""
    try:
        return ujoint_angle_limits(sec.vector(key, 2))
    except ValueError as exc:
        raise sec.error(key, str(exc)) from None


def hexapod_from_section(s: Section) -> Hexapod:
    """Build a :class:`~hexapod_ros.core.geometry.Hexapod` from the validated ``hexapod`` section of a config
    file."""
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
    base_z = base.number("joint_z")
    plat_z = plat.number("joint_z")
    home_z = s.number("platform_home_z")
    try:
        ab_normal, cd_normal = plate_normals(base_z, plat_z, home_z)
    except ValueError as exc:
        raise s.error("platform_home_z", str(exc)) from None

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
    try:
        yoke_dims = YokeGeometry.from_mapping(yoke.data, where=f"{s.where}: {s.prefix}.yoke").as_dict()
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc

    layout = joint_layout(rb, rp, center, sep_b, sep_p, base_z, plat_z, to_edge)
    return Hexapod(
        base_joints=layout.base_joints,
        platform_joints=layout.platform_joints,
        ab_axis=layout.ab_axis,
        cd_axis=layout.cd_axis,
        ab_normal=ab_normal,
        cd_normal=cd_normal,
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
