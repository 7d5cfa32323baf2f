"""Trajectory and pose-sequence files that ``hexapod-plan check`` and the planner node accept.

Formats (chosen by the file's suffix; documented in the README):

- ``.csv``: a header row of column names, then one row per sample. Columns ``t x y z roll pitch yaw`` in any
  order; each name may carry a unit in brackets (``t [s]``, ``x [mm]``, ``roll [deg]``; time ``s`` or ``ms``,
  translations ``m`` or ``mm``, rotations ``rad`` or ``deg``; default SI). ``t`` is required; a DOF column that is
  absent is zero (a surge-only file may hold just ``t`` and ``x``). Lines starting with ``#`` are comments.
- ``.npz``: arrays ``t`` (N,) in s and ``poses`` (N, 6) in m and rad.
- ``.yaml`` / ``.yml``: a pose sequence for point-to-point moves::

      units: {translation: mm, rotation: deg}   # optional; default m and rad
      move_time_s: 0                            # optional; 0 = the shortest the limits allow
      poses:                                    # one or more target poses of the motion datum
        - [0, 0, 50, 0, 0, 0]
        - [0, 0, 0, 0, 0, 10]

Poses are of the motion datum relative to its home, ``[x, y, z, roll, pitch, yaw]``, as on ``/hexapod/setpoint``.

Values beyond :data:`BOUNDS` are refused with the line (or pose) at fault before any check runs: times within
1e6 s (11 days), translations within 10 m and rotations within 10 rad (the hexapod's range is some 0.3 m and
45 degrees; the bounds stop numbers no check can handle and units off by 1000, the check refuses the rest), ``move_time_s`` at most 3600 s. Files must be UTF-8 text.
"""
from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from hexapod_ros.contract import DOFS
from hexapod_ros.io.config import read_text

__all__ = ["Trajectory", "PoseSequence", "TrajectoryFileError", "read_trajectory_file", "write_csv", "BOUNDS"]

_TIME_UNITS = {"s": 1.0, "ms": 1e-3}
_LIN_UNITS = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}
_ANG_UNITS = {"rad": 1.0, "deg": math.pi / 180.0}
#: Largest magnitudes accepted, SI: time (s), translation (m), rotation (rad); see the module docstring.
BOUNDS = {"t": 1e6, "translation": 10.0, "rotation": 10.0, "move_time_s": 3600.0}
MIN_STEP_S = 1e-6


class TrajectoryFileError(ValueError):
    """A trajectory file that cannot be read: the message names the file, and the line or key at fault."""


@dataclass
class Trajectory:
    times: np.ndarray  # (N,) s
    poses: np.ndarray  # (N, 6) m, rad
    source: str = ""


@dataclass
class PoseSequence:
    poses: np.ndarray  # (K, 6) m, rad
    move_time_s: float = 0.0
    source: str = ""


def _bound(name: str) -> tuple[float, str]:
    if name == "t":
        return BOUNDS["t"], "s"
    return (BOUNDS["translation"], "m") if name in DOFS[:3] else (BOUNDS["rotation"], "rad")


def _check_bounds(t: np.ndarray, P: np.ndarray, where: str, row_name=None) -> None:
    """Refuse |values| beyond :data:`BOUNDS`, naming the first sample (``row_name(i)``) and column at fault."""
    cols = [("t", t)] + [(d, P[:, j]) for j, d in enumerate(DOFS)]
    for name, v in cols:
        top, unit = _bound(name)
        bad = np.flatnonzero(np.abs(v) > top)
        if bad.size:
            i = int(bad[0])
            at = row_name(i) if row_name else f"sample {i}"
            raise TrajectoryFileError(f"{where}: {at}: {name} = {v[i]:g} {unit} is beyond +-{top:g} {unit} "
                                      "(a unit or a typo: the hexapod moves some 0.3 m and 45 degrees)")


def _check_steps(t: np.ndarray, where: str, row_name=None) -> None:
    """Refuse a time step that is positive but below :data:`MIN_STEP_S` (a rate above 1 MHz: a unit or a typo);
    steps that go back in time are the safety check's to report."""
    dt = np.diff(t)
    bad = np.flatnonzero((dt > 0) & (dt < MIN_STEP_S))
    if bad.size:
        i = int(bad[0]) + 1
        at = row_name(i) if row_name else f"sample {i}"
        raise TrajectoryFileError(f"{where}: {at}: a time step of {dt[i - 1]:g} s (a sample rate above 1 MHz)")


def _unit_scale(column: str, unit: str | None, where: str) -> float:
    name = column
    table = _TIME_UNITS if name == "t" else (_LIN_UNITS if name in DOFS[:3] else _ANG_UNITS)
    if unit is None:
        return 1.0
    if unit not in table:
        raise TrajectoryFileError(f"{where}: column '{column}': unknown unit '{unit}' "
                                  f"(use one of {', '.join(table)})")
    return table[unit]


def _parse_header(cells, where):
    cols = []
    for cell in cells:
        text = cell.strip()
        unit = None
        if "[" in text:
            if not text.endswith("]"):
                raise TrajectoryFileError(f"{where}: header cell '{cell}': a unit goes in brackets, like 'x [mm]'")
            text, unit = text[:-1].split("[", 1)
            text, unit = text.strip(), unit.strip()
        if text not in ("t",) + DOFS:
            raise TrajectoryFileError(f"{where}: unknown column '{text}' (expected t, {', '.join(DOFS)})")
        cols.append((text, _unit_scale(text, unit, where)))
    names = [c for c, _ in cols]
    dup = {c for c in names if names.count(c) > 1}
    if dup:
        raise TrajectoryFileError(f"{where}: column(s) {', '.join(sorted(dup))} appear more than once")
    if "t" not in names:
        raise TrajectoryFileError(f"{where}: no 't' column: every sample needs its time")
    return cols


def _read_csv(path: Path) -> Trajectory:
    where = str(path)
    rows = []
    linenos = []
    header = None
    text = read_text(path, TrajectoryFileError)
    if text.startswith("\ufeff"):  # a BOM from a spreadsheet export is not a column
        text = text[1:]
    if "\x00" in text:
        raise TrajectoryFileError(f"{where}: a NUL byte: a binary file, not CSV text")
    for lineno, row in enumerate(csv.reader(io.StringIO(text, newline="")), start=1):
        if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
            continue
        if header is None:
            header = _parse_header(row, f"{where}: line {lineno}")
            continue
        if len(row) != len(header):
            raise TrajectoryFileError(f"{where}: line {lineno}: expected {len(header)} values, got {len(row)}")
        try:
            vals = [float(c) for c in row]
        except ValueError:
            bad = next(c for c in row if not _is_float(c))
            raise TrajectoryFileError(f"{where}: line {lineno}: '{bad.strip()}' is not a number") from None
        if not all(math.isfinite(v) for v in vals):
            raise TrajectoryFileError(f"{where}: line {lineno}: NaN or infinite value")
        rows.append(vals)
        linenos.append(lineno)
    if header is None:
        raise TrajectoryFileError(f"{where}: empty file (no header row)")
    if not rows:
        raise TrajectoryFileError(f"{where}: a header but no samples")
    data = np.array(rows)
    t = None
    poses = np.zeros((data.shape[0], 6))
    for j, (name, scale) in enumerate(header):
        if name == "t":
            t = data[:, j] * scale
        else:
            poses[:, DOFS.index(name)] = data[:, j] * scale
    _check_bounds(t, poses, where, lambda i: f"line {linenos[i]}")
    _check_steps(t, where, lambda i: f"line {linenos[i]}")
    return Trajectory(t, poses, where)


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def _read_npz(path: Path) -> Trajectory:
    where = str(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("t", "poses") if k not in z.files]
            if missing:
                raise TrajectoryFileError(f"{where}: missing array(s) {', '.join(missing)} (has {', '.join(z.files)})")
            t, P = np.asarray(z["t"], float), np.asarray(z["poses"], float)
    except TrajectoryFileError:
        raise
    except Exception as exc:
        raise TrajectoryFileError(f"{where}: not a readable .npz file: {exc}") from exc
    if t.ndim != 1 or P.ndim != 2 or P.shape != (t.size, 6):
        raise TrajectoryFileError(f"{where}: expected t (N,) and poses (N, 6), got {t.shape} and {P.shape}")
    if not (np.isfinite(t).all() and np.isfinite(P).all()):
        raise TrajectoryFileError(f"{where}: NaN or infinite values")
    _check_bounds(t, P, where)
    _check_steps(t, where)
    return Trajectory(t, P, where)


def _read_yaml(path: Path) -> PoseSequence:
    where = str(path)
    try:
        doc = yaml.safe_load(read_text(path, TrajectoryFileError))
    except yaml.YAMLError as exc:
        raise TrajectoryFileError(f"{where}: malformed YAML: {exc}") from exc
    if not isinstance(doc, dict):
        raise TrajectoryFileError(f"{where}: expected a mapping with a 'poses' list")
    unknown = set(doc) - {"units", "move_time_s", "poses"}
    if unknown:
        raise TrajectoryFileError(f"{where}: unknown key(s) {', '.join(sorted(unknown))}")
    units = doc.get("units") or {}
    if not isinstance(units, dict) or set(units) - {"translation", "rotation"}:
        raise TrajectoryFileError(f"{where}: units: expected {{translation: m|mm, rotation: rad|deg}}")
    lin = units.get("translation", "m")
    ang = units.get("rotation", "rad")
    if lin not in _LIN_UNITS:
        raise TrajectoryFileError(f"{where}: units.translation: unknown unit '{lin}' (use {', '.join(_LIN_UNITS)})")
    if ang not in _ANG_UNITS:
        raise TrajectoryFileError(f"{where}: units.rotation: unknown unit '{ang}' (use {', '.join(_ANG_UNITS)})")
    poses = doc.get("poses")
    if not isinstance(poses, list) or not poses:
        raise TrajectoryFileError(f"{where}: poses: expected a non-empty list of [x, y, z, roll, pitch, yaw]")
    arr = []
    for i, p in enumerate(poses):
        if (not isinstance(p, list) or len(p) != 6
                or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in p)):
            raise TrajectoryFileError(f"{where}: poses[{i}]: expected 6 numbers, got {p!r}")
        if not all(isinstance(v, float) or abs(v) < 1e300 for v in p) or not all(
                math.isfinite(float(v)) for v in p):
            raise TrajectoryFileError(f"{where}: poses[{i}]: NaN or infinite value")
        arr.append(p)
    P = np.array(arr, dtype=float)
    P[:, :3] *= _LIN_UNITS[lin]
    P[:, 3:] *= _ANG_UNITS[ang]
    _check_bounds(np.zeros(len(P)), P, where, lambda i: f"poses[{i}]")
    mt = doc.get("move_time_s", 0.0)
    if (isinstance(mt, bool) or not isinstance(mt, (int, float)) or not math.isfinite(float(mt)) or mt < 0
            or mt > BOUNDS["move_time_s"]):
        raise TrajectoryFileError(f"{where}: move_time_s: expected a number >= 0 and at most "
                                  f"{BOUNDS['move_time_s']:g} s, got {mt!r}")
    return PoseSequence(P, float(mt), where)


def read_trajectory_file(path) -> Trajectory | PoseSequence:
    """Read a trajectory (``.csv``, ``.npz``) or a pose sequence (``.yaml``); errors name the file and the fault."""
    path = Path(path)
    if not path.is_file():
        raise TrajectoryFileError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return _read_csv(path)
    if suffix == ".npz":
        return _read_npz(path)
    if suffix in (".yaml", ".yml"):
        return _read_yaml(path)
    raise TrajectoryFileError(f"{path}: unknown trajectory format '{suffix}' (use .csv, .npz or .yaml)")


def write_csv(path, times, poses) -> None:
    """Write a trajectory as CSV in SI units (the format :func:`read_trajectory_file` reads)."""
    buf = io.StringIO()
    buf.write("t [s],x [m],y [m],z [m],roll [rad],pitch [rad],yaw [rad]\n")
    np.savetxt(buf, np.column_stack([times, poses]), delimiter=",", fmt="%.9g")
    Path(path).write_text(buf.getvalue())
