"""The yoke clearance table's file and its disk cache (paper, Joint Kinematics / figure 3).

:func:`save_table` / :func:`load_table` write and read a :class:`~hexapod_ros.core.clearance.ClearanceTable` as
``.npz`` (values, grid, key, geometry as JSON); :func:`load_or_build` gives the table of a yoke geometry and a grid
from the cache (:mod:`hexapod_ros.io.cache`), built once with :func:`~hexapod_ros.core.clearance.build_table`
otherwise; :func:`table_for_hexapod` is the same for a :class:`~hexapod_ros.core.geometry.Hexapod`'s yokes.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from hexapod_ros.core.clearance import (TABLE_FORMAT, ClearanceTable, YokeGeometry, as_geometry, build_table,
                                        grid_intervals)
from hexapod_ros.io.cache import cache_folder, load_or_compute, save_npz_atomic

__all__ = ["save_table", "load_table", "default_cache_dir", "load_or_build", "table_for_hexapod"]


def save_table(table: ClearanceTable, path: str | os.PathLike) -> Path:
    """Write ``table`` as ``.npz`` (values, grid, key, geometry as JSON) to ``path``, atomically; sets ``table.path``.

    The file is written to a temporary file in the same folder and moved into place with ``os.replace``, so a
    reader never sees a half-written table.
    """
    path = Path(path)
    save_npz_atomic(path, values=table.values, step_deg=np.float64(table.step_deg),
                    max_deg=np.float64(table.max_deg), key=np.str_(table.key),
                    geometry=np.str_(json.dumps(table.geometry, sort_keys=True)),
                    format=np.int64(TABLE_FORMAT), build_seconds=np.float64(table.build_seconds))
    table.path = path
    return path


def load_table(path: str | os.PathLike, expected_key: str | None = None) -> ClearanceTable:
    """Read a table written by :func:`save_table`.

    The stored key is checked twice: against the key recomputed from the stored geometry and grid (the file is
    consistent and of this :data:`~hexapod_ros.core.clearance.TABLE_FORMAT`), and against ``expected_key`` if given
    (the file is for the wanted geometry and grid).

    Raises
    ------
    ValueError
        The file is not a clearance table, is of another format, or its key does not match.
    OSError
        The file cannot be read.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            fmt = int(z["format"])
            values = np.array(z["values"])
            step_deg = float(z["step_deg"])
            max_deg = float(z["max_deg"])
            key = str(z["key"])
            geometry = json.loads(str(z["geometry"]))
            build_seconds = float(z["build_seconds"]) if "build_seconds" in z.files else float("nan")
    except OSError:
        raise
    except Exception as exc:  # a zip/npz/JSON that is not ours
        raise ValueError(f"{path}: not a clearance table ({type(exc).__name__}: {exc})") from exc
    if fmt != TABLE_FORMAT:
        raise ValueError(f"{path}: table format {fmt}, expected {TABLE_FORMAT}")
    try:
        recomputed = YokeGeometry.from_mapping(geometry, where=f"{path}: geometry").key(step_deg, max_deg)
    except ValueError as exc:
        raise ValueError(f"{path}: stored geometry is invalid: {exc}") from exc
    if recomputed != key:
        raise ValueError(f"{path}: stored key {key} does not match its geometry and grid ({recomputed})")
    if expected_key is not None and key != expected_key:
        raise ValueError(f"{path}: table key {key} does not match the expected key {expected_key}")
    table = ClearanceTable(values, step_deg, key, geometry, max_deg=max_deg, build_seconds=build_seconds)
    table.path = path
    return table


def default_cache_dir() -> Path:
    """``$HEXAPOD_CACHE`` if set, else ``~/.cache/hexapod_ros`` (:func:`hexapod_ros.io.cache.cache_folder`)."""
    return cache_folder()


def load_or_build(geom: YokeGeometry | Mapping[str, Any] | None = None, step_deg: float = 0.1,
                  cache_dir: str | os.PathLike | None = None, progress: bool = True,
                  max_deg: float = 90.0) -> ClearanceTable:
    """The clearance table for ``geom`` and the grid, from the cache or built once and cached.

    The cache file is ``<cache_dir>/yoke_clearance_<key>.npz`` with the key of :meth:`YokeGeometry.key`. A file that
    is missing, unreadable, of another format or whose key does not match is (re)built with
    :func:`~hexapod_ros.core.clearance.build_table` and saved atomically (temporary file + ``os.replace``), so
    concurrent builders never leave a broken file.

    Parameters
    ----------
    geom : YokeGeometry or mapping or None
        Yoke dimensions (None: :data:`~hexapod_ros.core.clearance.DEFAULT_YOKE`).
    step_deg : float
        Grid step, degrees.
    cache_dir : path, optional
        Default :func:`default_cache_dir` (``$HEXAPOD_CACHE`` or ``~/.cache/hexapod_ros``).
    progress : bool
        Progress bar while building.
    max_deg : float
        Grid extent, degrees.

    Returns
    -------
    ClearanceTable
        ``built`` tells whether it was built by this call; ``path`` is the cache file (None, with a
        ``RuntimeWarning``, if the cache folder cannot be written).
    """
    g = as_geometry(geom)
    grid_intervals(step_deg, max_deg)
    key = g.key(step_deg, max_deg)
    folder = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    table, built = load_or_compute(
        folder / f"yoke_clearance_{key}.npz", lambda path: load_table(path, expected_key=key),
        lambda: build_table(g, step_deg=step_deg, max_deg=max_deg, progress=progress),
        lambda path, table: save_table(table, path),
        unwritable_warning="clearance table")
    table.built = built
    return table


def table_for_hexapod(hexapod, cache_dir: str | os.PathLike | None = None, progress: bool = True) -> ClearanceTable:
    """The clearance table of a :class:`~hexapod_ros.core.geometry.Hexapod`'s yokes at its configured grid step."""
    return load_or_build(hexapod.yoke, step_deg=hexapod.clearance_step_deg, cache_dir=cache_dir, progress=progress)
