"""The experiment set-up YAML of the contract (``/hexapod/setup``): frames, gravity, payload, fluid, prediction.

:func:`parse_setup` validates the text and returns a :class:`Setup`; missing optional keys take the contract's
meanings (``fluid: null`` is dry, ``hydrodynamics: null`` means no prediction). Errors name the file and the key.

Unknown keys are refused, with the nearest known key (``fluids`` -> ``fluid``): a typo must not turn a wet test
into a dry one or put the default gravity in place of the intended one. Known keys are the contract's, its v2
``imu_in_platform``, the project's ``geometry`` (capytaine's body, :mod:`hexapod_ros.core.hydro`) and
``fluid.water_depth``, and free-text ``description``, ``operator`` and ``notes`` (kept in ``Setup.extra``).
``imu_in_platform`` (the IMU's pose in ``platform``, validated like the other frames) is ``Setup.imu_in_platform``,
None when absent or null: a set-up without an IMU is as valid as before.

Physically absurd values are refused with the range expected (:data:`RANGES`; NaN and infinities everywhere):

================================  ===================  ==============================================================
key                               accepted             why
================================  ===================  ==============================================================
frames' x y z, cg, top, surface   -5 .. 5 m            the rig's frames lie within metres of the base (3 m deep tank)
frames' roll pitch yaw            -pi .. pi rad        one turn
``gravity``                       9.7 .. 9.9 m/s^2     Earth's surface: 9.780 (equator) to 9.832 (poles)
``payload.mass``                  0 .. 1000 kg         paper: 100 kg tuned, 500 kg rated; 6 x 2.2 kN hold ~1300 kg
``payload.inertia_at_cg``         -2000 .. 2000 kg m2  500 kg at 2 m
``fluid.density``                 950 .. 1100 kg/m^3   fresh water 992 .. 1000 at tank temperatures, sea water ~1025
``fluid.water_depth``             0 .. 50 m            the IIHR tank is 3 m deep
``geometry.diameter``, ``length``  0 .. 3.048 m         paper: 3.048 m (10 ft), the practical upper limit on a model
``hydrodynamics.frequencies_hz``  0 .. 100 Hz, rising  the hexapod moves at 0.25 .. 5 Hz
``hydrodynamics`` matrices        finite, |v| <= 1e7   kg, kg m, kg m^2; N s/m ...
================================  ===================  ==============================================================

A payload of 16670 (grams for kilograms) is refused, not identified as an added mass of -16653 kg.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from hexapod_ros.io.config import ConfigError, Section, parse_yaml, read_text
from hexapod_ros.core.dynamics import GRAVITY, Payload

__all__ = ["Setup", "parse_setup", "load_setup", "default_setup_text", "check_setup_matches", "SETUP_KEYS",
           "RANGES"]

FRAME_KEYS = ("platform_home_in_base", "motion_datum_in_platform", "load_cell_in_platform", "imu_in_platform")
METADATA_KEYS = ("description", "operator", "notes")
SETUP_KEYS = FRAME_KEYS[:3] + ("gravity", "payload", "fluid", "hydrodynamics", "geometry", "imu_in_platform") \
    + METADATA_KEYS
PAYLOAD_KEYS = ("mass", "cg_in_platform", "inertia_at_cg")
FLUID_KEYS = ("density", "free_surface_z_in_base", "water_depth")
GEOMETRY_KEYS = ("kind", "diameter", "length", "top_in_platform")
HYDRO_KEYS = ("source", "frequencies_hz", "added_mass", "damping", "added_mass_inf")

#: key -> (low, high, unit, why): the ranges of the module docstring.
RANGES = {
    "position": (-5.0, 5.0, "m", "the rig's frames lie within metres of the base"),
    "angle": (-math.pi, math.pi, "rad", "one turn"),
    "gravity": (9.7, 9.9, "m/s^2", "Earth's surface gravity is 9.780 to 9.832"),
    "payload.mass": (0.0, 1000.0, "kg", "the hexapod is rated for 500 kg; a mass in grams is 1000 times too large"),
    "payload.inertia_at_cg": (-2000.0, 2000.0, "kg m^2", "500 kg at 2 m"),
    "fluid.density": (950.0, 1100.0, "kg/m^3", "fresh water is 992 to 1000, sea water about 1025"),
    "fluid.water_depth": (0.0, 50.0, "m", "the IIHR tank is 3 m deep"),
    "geometry.size": (0.0, 3.048, "m", "3.048 m is the practical upper limit on a model's length"),
    "hydrodynamics.frequencies_hz": (0.0, 100.0, "Hz", "the hexapod moves at 0.25 to 5 Hz"),
    "hydrodynamics.matrix": (-1e7, 1e7, "SI", "added mass in kg, damping in N s/m, and their moments"),
}


@dataclass
class Setup:
    platform_home_in_base: np.ndarray
    motion_datum_in_platform: np.ndarray
    load_cell_in_platform: np.ndarray
    gravity: float
    payload: Payload
    fluid: dict | None = None
    hydrodynamics: dict | None = None
    text: str = ""
    extra: dict = field(default_factory=dict)
    #: the IMU's pose in ``platform`` [x y z roll pitch yaw] (contract v2, optional); None when absent
    imu_in_platform: np.ndarray | None = None


def _pose(s: Section, key: str, n: int = 6) -> np.ndarray:
    """A frame's pose (x y z in m, then roll pitch yaw in rad) or a point (n = 3), each value in its range."""
    v = np.array(s.vector(key, n))
    for i, x in enumerate(v):
        lo, hi, unit, why = RANGES["position" if i < 3 else "angle"]
        if not lo <= x <= hi:
            raise s.error(key, f"element {i} ({('x', 'y', 'z', 'roll', 'pitch', 'yaw')[i]}): expected {lo:g} to "
                               f"{hi:g} {unit} ({why}), got {x:g}")
    return v


def _array(s: Section, key: str, shape: tuple | None, what: str) -> np.ndarray:
    """Finite numbers of ``shape`` (None: a flat list) within the range ``RANGES[what]``."""
    lo, hi, unit, why = RANGES[what]
    value = s.raw(key)
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        want = "a list of numbers" if shape is None else f"{' x '.join(map(str, shape))} numbers"
        raise s.error(key, f"expected {want}, got {str(value)[:60]!r}") from None
    if shape is None and a.ndim != 1:
        raise s.error(key, f"expected a flat list of numbers, got shape {a.shape}")
    if shape is not None and a.shape != shape:
        raise s.error(key, f"expected {' x '.join(map(str, shape))} values, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise s.error(key, "NaN or infinite value")
    if a.size and not (lo <= a.min() and a.max() <= hi):
        raise s.error(key, f"values expected within {lo:g} to {hi:g} {unit} ({why}), got {a.min():g} to {a.max():g}")
    return a


def _ranged(s: Section, key: str, name: str, **sign) -> float:
    """A number first checked for its sign (``gt``/``ge``), then for its range ``RANGES[name]``."""
    s.number(key, **sign)
    lo, hi, unit, why = RANGES[name]
    return s.within(key, lo, hi, unit, why)


def parse_setup(text: str, where: str = "set-up YAML") -> Setup:
    """Validate a set-up YAML (see the module docstring); errors name ``where`` and the key."""
    doc = parse_yaml(text, where)
    s = Section(doc if doc is not None else {}, where)
    s.check_unknown(SETUP_KEYS)
    for key in METADATA_KEYS:
        if s.has(key):
            s.string(key)
    poses = {key: _pose(s, key) for key in FRAME_KEYS[:3]}
    imu = _pose(s, "imu_in_platform") if s.has("imu_in_platform") else None
    gravity = _ranged(s, "gravity", "gravity", gt=0) if s.has("gravity") else GRAVITY

    pl = s.section("payload")
    pl.check_unknown(PAYLOAD_KEYS)
    mass = _ranged(pl, "mass", "payload.mass", ge=0)
    cg = _pose(pl, "cg_in_platform", 3)
    inertia = np.array(pl.matrix("inertia_at_cg", 3, 3))
    lo, hi, unit, why = RANGES["payload.inertia_at_cg"]
    if np.abs(inertia).max() > hi:
        raise pl.error("inertia_at_cg", f"values expected within {lo:g} to {hi:g} {unit} ({why}), got "
                                        f"{np.abs(inertia).max():g}")
    try:
        payload = Payload(mass, tuple(cg.tolist()), tuple(map(tuple, inertia.tolist())))
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}") from None

    fluid = s.raw("fluid", None)
    if fluid is not None:
        f = s.section("fluid")
        f.check_unknown(FLUID_KEYS)
        _ranged(f, "density", "fluid.density", gt=0)
        lo, hi, unit, why = RANGES["position"]
        f.within("free_surface_z_in_base", lo, hi, unit, why)
        if f.has("water_depth"):
            _ranged(f, "water_depth", "fluid.water_depth", gt=0)
    if s.has("geometry"):
        g = s.section("geometry")
        g.check_unknown(GEOMETRY_KEYS)
        g.string("kind", choices=("vertical_cylinder",))
        for key in ("diameter", "length"):
            _ranged(g, key, "geometry.size", gt=0)
        _pose(g, "top_in_platform", 3)
    hydro = s.raw("hydrodynamics", None)
    if hydro is not None:
        hs = s.section("hydrodynamics")
        hs.check_unknown(HYDRO_KEYS)
        if hs.has("source"):
            hs.string("source")
        freqs = _array(hs, "frequencies_hz", None, "hydrodynamics.frequencies_hz")
        if freqs.size == 0 or freqs.min() <= 0 or np.any(np.diff(freqs) <= 0):
            raise hs.error("frequencies_hz", f"expected one or more frequencies > 0 Hz in increasing order, got "
                                             f"{freqs.tolist()[:8]}")
        for key in ("added_mass", "damping"):
            _array(hs, key, (freqs.size, 6, 6), "hydrodynamics.matrix")
        if hs.has("added_mass_inf"):
            _array(hs, "added_mass_inf", (6, 6), "hydrodynamics.matrix")
    extra = {k: v for k, v in dict(s.data).items() if k not in SETUP_KEYS[:7] + ("imu_in_platform",)}
    return Setup(platform_home_in_base=poses["platform_home_in_base"],
                 motion_datum_in_platform=poses["motion_datum_in_platform"],
                 load_cell_in_platform=poses["load_cell_in_platform"], gravity=gravity, payload=payload,
                 fluid=fluid, hydrodynamics=hydro, text=text, extra=extra, imu_in_platform=imu)


def load_setup(path) -> Setup:
    """Read and validate a set-up file (see :func:`parse_setup`); errors name the file."""
    path = Path(path)
    return parse_setup(read_text(path), str(path))


def default_setup_text(home_z: float) -> str:
    """The paper's dry cylinder (Table 1): 16.67 kg, cg 37.5 cm below the platform origin, motions about the cg."""
    doc: dict[str, Any] = {
        "platform_home_in_base": [0.0, 0.0, float(home_z), 0.0, 0.0, 0.0],
        "motion_datum_in_platform": [0.0, 0.0, -0.375, 0.0, 0.0, 0.0],
        "load_cell_in_platform": [0.0, 0.0, -0.121, 0.0, 0.0, 0.0],
        "gravity": GRAVITY,
        "payload": {"mass": 16.67, "cg_in_platform": [0.0, 0.0, -0.375],
                    "inertia_at_cg": [[0.7, 0.0, 0.0], [0.0, 0.7, 0.0], [0.0, 0.0, 0.1]]},
        "fluid": None,
        "hydrodynamics": None,
    }
    return yaml.safe_dump(doc, sort_keys=False)


def check_setup_matches(setup: Setup, hexapod, where: str = "set-up YAML", tol: float = 1e-6) -> None:
    """Refuse a set-up whose ``platform_home_in_base`` is not the hexapod's home: the datum would be misplaced."""
    home = hexapod.home_pose_in_base
    if np.abs(np.asarray(setup.platform_home_in_base) - home).max() > tol:
        raise ConfigError(f"{where}: platform_home_in_base {list(setup.platform_home_in_base)} does not match the "
                          f"hexapod's home {home.tolist()} (hexapod.platform_home_z in the hexapod config)")
