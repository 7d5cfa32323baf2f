"""The panel-code hydrodynamics through files: the ``.npz`` disk cache of capytaine's solution and the set-up YAML's
``geometry`` and ``fluid`` keys turned into a prediction (the computation itself is :mod:`hexapod_ros.core.hydro`).

- :func:`cached_vertical_cylinder`: :func:`~hexapod_ros.core.hydro.vertical_cylinder` through the disk cache
  (:mod:`hexapod_ros.io.cache`);
- :func:`from_geometry` / :func:`from_setup`: the project's ``geometry`` key of the set-up YAML
  (``geometry: {kind: vertical_cylinder, diameter, length, top_in_platform: [x, y, z]}``) with the set-up's frames and
  ``fluid`` (``density``, ``free_surface_z_in_base``, optional project key ``water_depth``) turned into a prediction.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from hexapod_ros.core.hydro import (DEFAULT_PANEL_SIZE, PAPER_FREQUENCIES_HZ, Hydrodynamics, check_cylinder,
                                    vertical_cylinder)
from hexapod_ros.io.cache import cache_folder, content_key, load_or_compute, save_npz_atomic
from hexapod_ros.io.config import ConfigError, Section

__all__ = ["cached_vertical_cylinder", "default_hydro_cache_dir", "from_geometry", "from_setup"]

_CACHE_FORMAT = 1


# ---------------------------------------------------------------------------------------------------- cache
def default_hydro_cache_dir() -> Path:
    """``$HEXAPOD_CACHE/hydro`` if ``HEXAPOD_CACHE`` is set, else ``~/.cache/hexapod_ros/hydro``."""
    return cache_folder("hydro")


def _cache_key(params: dict) -> str:
    import capytaine as cpt  # heavy (seconds to import): only when a cached solution is asked for

    return content_key({"format": _CACHE_FORMAT, "capytaine": cpt.__version__, "kind": "vertical_cylinder",
                        **params})


def cached_vertical_cylinder(diameter: float, length: float, top_depth: float, datum_below_top: float = 0.0,
                             frequencies_hz: Sequence[float] = PAPER_FREQUENCIES_HZ, density: float = 1000.0,
                             gravity: float = 9.80665, water_depth: float | None = None,
                             panel_size: float = DEFAULT_PANEL_SIZE,
                             cache_dir: str | os.PathLike | None = None) -> Hydrodynamics:
    """:func:`~hexapod_ros.core.hydro.vertical_cylinder` through a disk cache.

    The file is ``<cache_dir>/vertical_cylinder_<sha256>.npz``, the key a sha256 of every parameter (floats by their
    exact ``repr``) and the capytaine version; ``cache_dir`` defaults to :func:`default_hydro_cache_dir`. A missing,
    unreadable or mismatching file is recomputed and written atomically (temporary file in the same folder, then
    ``os.replace``), so concurrent callers never see half a file.
    """
    f = check_cylinder(diameter, length, top_depth, datum_below_top, density, gravity, water_depth, frequencies_hz)
    params = {"diameter": repr(float(diameter)), "length": repr(float(length)), "top_depth": repr(float(top_depth)),
              "datum_below_top": repr(float(datum_below_top)), "frequencies_hz": [repr(float(v)) for v in f],
              "density": repr(float(density)), "gravity": repr(float(gravity)),
              "water_depth": None if water_depth is None else repr(float(water_depth)),
              "panel_size": repr(float(panel_size))}
    key = _cache_key(params)
    folder = Path(cache_dir) if cache_dir is not None else default_hydro_cache_dir()
    hd, _ = load_or_compute(
        folder / f"vertical_cylinder_{key}.npz", lambda path: _load_cached(path, key),
        lambda: vertical_cylinder(diameter, length, top_depth, datum_below_top, f, density, gravity, water_depth,
                                  panel_size),
        lambda path, hd: _save(path, key, hd))
    return hd


def _load_cached(path: Path, key: str) -> Hydrodynamics:
    """The cached prediction; ValueError for a file of another key or format, or one that is not ours (corrupt)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key or int(z["format"]) != _CACHE_FORMAT:
                raise ValueError(f"{path}: a cached prediction of another key or format")
            return Hydrodynamics(z["frequencies_hz"], z["added_mass"], z["damping"], str(z["source"]),
                                 z["added_mass_inf"] if bool(z["has_inf"]) else None)
    except (OSError, ValueError):
        raise
    except Exception as exc:  # a corrupt zip (BadZipFile), a missing field and the like: recompute
        raise ValueError(f"{path}: not a cached prediction ({type(exc).__name__}: {exc})") from exc


def _save(path: Path, key: str, hd: Hydrodynamics) -> None:
    save_npz_atomic(path, key=np.str_(key), format=np.int64(_CACHE_FORMAT), frequencies_hz=hd.frequencies_hz,
                    added_mass=hd.added_mass, damping=hd.damping, source=np.str_(hd.source),
                    has_inf=np.bool_(hd.added_mass_inf is not None),
                    added_mass_inf=hd.added_mass_inf if hd.added_mass_inf is not None else np.zeros((6, 6)))


# --------------------------------------------------------------------------------------- from the set-up YAML
_GEOMETRY_KINDS = ("vertical_cylinder",)


def from_geometry(geometry: Mapping[str, Any], setup, *, frequencies_hz: Sequence[float] = PAPER_FREQUENCIES_HZ,
                  panel_size: float = DEFAULT_PANEL_SIZE, cache_dir: str | os.PathLike | None = None,
                  where: str = "set-up YAML") -> Hydrodynamics:
    """The prediction for the set-up's ``geometry`` key (a project key of the set-up YAML), about its motion datum.

    ``geometry: {kind: vertical_cylinder, diameter: D, length: L, top_in_platform: [x, y, z]}`` places the centre of
    the cylinder's top face in the ``platform`` frame, axis along the platform's z. With the contract's frames
    ("``platform`` coincides with ``base`` translated to the platform's home height at home"): at home a point p of
    ``platform`` is at ``platform_home_in_base[:3] + p`` in ``base``; the free surface is the plane
    z = ``fluid.free_surface_z_in_base``; the optional project key ``fluid.water_depth`` (m below the free surface)
    gives a finite depth, else the depth is infinite. Home and datum rotations must be zero (refused otherwise).
    A datum off the cylinder's axis is handled by the rigid-body rule (:meth:`Hydrodynamics.moved`).

    ``setup`` is a :class:`hexapod_ros.io.setup.Setup` (anything with ``platform_home_in_base``,
    ``motion_datum_in_platform``, ``gravity`` and ``fluid``). Errors (ConfigError, a ValueError) name the key.
    """
    if not isinstance(geometry, Mapping):
        raise ConfigError(f"{where}: geometry: expected a mapping, got {type(geometry).__name__}")
    g = Section(geometry, where, "geometry")
    g.string("kind", choices=_GEOMETRY_KINDS)  # only vertical_cylinder so far
    g.check_unknown(("kind", "diameter", "length", "top_in_platform"))
    diameter = g.number("diameter", gt=0)
    length = g.number("length", gt=0)
    top = np.array(g.vector("top_in_platform", 3))

    fluid = getattr(setup, "fluid", None)
    if fluid is None:
        raise ConfigError(f"{where}: fluid: the set-up is dry (fluid: null): no hydrodynamics to compute")
    fl = Section(fluid, where, "fluid")
    density = fl.number("density", gt=0)
    fs_z = fl.number("free_surface_z_in_base")
    water_depth = fl.number("water_depth", gt=0) if fl.has("water_depth") else None

    home = np.asarray(setup.platform_home_in_base, dtype=float)
    datum = np.asarray(setup.motion_datum_in_platform, dtype=float)
    if home.shape != (6,) or np.any(home[3:] != 0.0):
        raise ConfigError(f"{where}: platform_home_in_base: a rotated home ({home[3:].tolist()} rad) is not handled "
                          f"by the hydrodynamics helper (needs roll = pitch = yaw = 0)")
    if datum.shape != (6,) or np.any(datum[3:] != 0.0):
        raise ConfigError(f"{where}: motion_datum_in_platform: rotated motion_datum axes ({datum[3:].tolist()} rad) "
                          f"are not handled by the hydrodynamics helper (needs roll = pitch = yaw = 0)")
    top_z = home[2] + top[2]
    top_depth = fs_z - top_z
    if not top_depth > 0:
        raise ConfigError(f"{where}: geometry.top_in_platform: the cylinder's top (z = {top_z:g} m in base) is not "
                          f"below the free surface (fluid.free_surface_z_in_base = {fs_z:g}): the body pierces the "
                          f"free surface or is out of the water, which this helper does not handle")
    if water_depth is not None and top_depth + length >= water_depth:
        raise ConfigError(f"{where}: fluid.water_depth: the cylinder's bottom ({top_depth + length:g} m below the "
                          f"free surface) is not above the tank's bottom ({water_depth:g} m)")
    datum_below_top = top[2] - datum[2]
    gravity = float(getattr(setup, "gravity", 9.80665))
    hd = cached_vertical_cylinder(diameter, length, float(top_depth), float(datum_below_top),
                                  frequencies_hz=frequencies_hz, density=density, gravity=gravity,
                                  water_depth=water_depth, panel_size=panel_size, cache_dir=cache_dir)
    offset = np.array([datum[0] - top[0], datum[1] - top[1], 0.0])
    if np.any(offset):
        hd = hd.moved(offset)
    return hd


def from_setup(setup, **kwargs) -> Hydrodynamics | None:
    """The prediction for a set-up: its own ``hydrodynamics`` if given, else computed from its ``geometry`` key
    (:func:`from_geometry`), else None (dry, or no geometry)."""
    if getattr(setup, "hydrodynamics", None) is not None:
        try:
            return Hydrodynamics.from_setup_dict(setup.hydrodynamics)
        except ValueError as exc:
            raise ConfigError(f"{kwargs.get('where', 'set-up YAML')}: {exc}") from exc
    geometry = getattr(setup, "extra", {}).get("geometry")
    if geometry is None or getattr(setup, "fluid", None) is None:
        return None
    return from_geometry(geometry, setup, **kwargs)
