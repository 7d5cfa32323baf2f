"""ATI's XML calibration files (``.cal``) and the load-cell node's YAML (``config/loadcell.yaml``).

An ATI DAQ calibration file looks like this (attributes not listed are read when present and otherwise ignored)::

    <FTSensor Serial="FT12345" BodyStyle="Omega160" Family="DAQ" NumGages="6" CalFileVersion="1.1">
      <Calibration PartNumber="SI-1000-120" CalDate="..." ForceUnits="N" TorqueUnits="N-m" DistUnits="m"
                   OutputRange="20" OutputBipolar="True" GainMultiplier="1" ...>
        <Axis Name="Fx" values="g0 g1 g2 g3 g4 g5" max="1000" scale="0.4"/>     x 6, calibration frame, scaled
        <BasicTransform Dx="0" Dy="0" Dz="0.0218" Rx="0" Ry="0" Rz="0"/>
        <UserAxis Name="Fx" values="g0 g1 g2 g3 g4 g5" max="1000"/>              x 6, what a user's software reads
      </Calibration>
    </FTSensor>

Each ``values`` row gives one output (Fx .. Tz) per volt of each gauge. ``UserAxis`` rows are used when present
(ATI's files say so). A file without them (older files) is read from ``Axis`` rows divided by their ``scale``,
then moved to the standard reporting frame by ``BasicTransform`` (D in ``DistUnits``, R in degrees). The matrix is
converted to SI (N and N m per volt). ``max`` is the rated range of the axis, ``OutputRange`` the transducer's output
span in volts (20 = +-10 V when bipolar): the gauge range used for saturation is the smaller of it and the DAQ's.

Every error is a :class:`AtiCalError` naming the file, the element and the attribute that is wrong, e.g.
``ati.cal: <UserAxis Name="Tz">: attribute 'values': expected 6 numbers, got 5``.

:func:`load_loadcell_config` reads and validates ``config/loadcell.yaml`` (see that file) into a
:class:`LoadcellConfig` whose ``calibration`` is ready for the node.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hexapod_ros.io.config import ConfigError, config_dir, load_yaml
from hexapod_ros.core.calibration import (NI9239_RANGE_V, Calibration, CalibrationError,
                                          frame_transform_matrix)

__all__ = ["AtiCalError", "AtiCalFile", "parse_ati_cal", "read_ati_cal", "LoadcellConfig", "load_loadcell_config",
           "FORCE_UNITS", "TORQUE_UNITS", "DIST_UNITS", "AXIS_NAMES"]

AXIS_NAMES = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")
_LBF = 4.4482216152605
_KGF = 9.80665
FORCE_UNITS = {"N": 1.0, "kN": 1e3, "lbf": _LBF, "lb": _LBF, "klbf": 1e3 * _LBF, "kgf": _KGF, "kg": _KGF,
               "gf": 1e-3 * _KGF, "g": 1e-3 * _KGF}
TORQUE_UNITS = {"N-m": 1.0, "Nm": 1.0, "N.m": 1.0, "N-mm": 1e-3, "Nmm": 1e-3, "N-cm": 1e-2, "kN-m": 1e3,
                "lbf-in": _LBF * 0.0254, "lb-in": _LBF * 0.0254, "lbf-ft": _LBF * 0.3048, "lb-ft": _LBF * 0.3048,
                "kgf-cm": _KGF * 1e-2, "kg-cm": _KGF * 1e-2, "gf-cm": _KGF * 1e-5, "g-cm": _KGF * 1e-5}
DIST_UNITS = {"m": 1.0, "mm": 1e-3, "cm": 1e-2, "in": 0.0254, "ft": 0.3048}


class AtiCalError(ValueError):
    """An ATI calibration file that cannot be read or does not hold a usable calibration."""


@dataclass(frozen=True)
class AtiCalFile:
    """What a ``.cal`` file says, in SI: ``matrix`` (6 x 6, volts -> N, N m), ``max_load`` (6,), and the rest."""

    path: str
    serial: str
    body_style: str
    part_number: str
    cal_date: str
    force_units: str
    torque_units: str
    matrix: np.ndarray
    max_load: np.ndarray
    output_range_v: float | None  # the transducer's +- range in volts, None when the file does not say
    source: str  # "UserAxis" or "Axis+BasicTransform"

    def calibration(self, **kwargs) -> Calibration:
        """A :class:`Calibration` of this file; ``kwargs`` (tool_transform, reaction, saturation_margin_v,
        gauge_range_v, bias) as in Calibration. The gauge range defaults to the smaller of the transducer's and the
        NI 9239's."""
        rng = kwargs.pop("gauge_range_v", NI9239_RANGE_V)
        if self.output_range_v is not None:
            rng = min(rng, self.output_range_v)
        return Calibration(matrix=self.matrix, serial=self.serial, max_load=self.max_load, gauge_range_v=rng,
                           **kwargs)


def _tag(el: ET.Element) -> str:
    name = el.get("Name")
    return f'<{el.tag} Name="{name}">' if name is not None else f"<{el.tag}>"


def _attr(where: str, el: ET.Element, name: str, required: bool = True) -> str | None:
    value = el.get(name)
    if value is None and required:
        raise AtiCalError(f"{where}: {_tag(el)}: missing attribute '{name}'")
    return value


def _number(where: str, el: ET.Element, name: str, required: bool = True, positive: bool = False) -> float | None:
    text = _attr(where, el, name, required)
    if text is None:
        return None
    try:
        v = float(text)
    except ValueError:
        raise AtiCalError(f"{where}: {_tag(el)}: attribute '{name}': expected a number, got {text!r}") from None
    if not math.isfinite(v) or (positive and v <= 0):
        raise AtiCalError(f"{where}: {_tag(el)}: attribute '{name}': expected a finite number"
                          f"{' > 0' if positive else ''}, got {text!r}")
    return v


def _unit(where: str, el: ET.Element, name: str, table: dict) -> tuple[str, float]:
    text = _attr(where, el, name)
    if text not in table:
        raise AtiCalError(f"{where}: {_tag(el)}: attribute '{name}': unknown unit {text!r} "
                          f"(known: {', '.join(table)})")
    return text, table[text]


def _axes(where: str, cal: ET.Element, tag: str, with_scale: bool):
    """{name: (row (6,), max, scale)} of the ``tag`` elements, or None when there are none."""
    els = cal.findall(tag)
    if not els:
        return None
    rows = {}
    for el in els:
        name = _attr(where, el, "Name")
        if name not in AXIS_NAMES:
            raise AtiCalError(f"{where}: {_tag(el)}: attribute 'Name': expected one of {', '.join(AXIS_NAMES)}, "
                              f"got {name!r}")
        if name in rows:
            raise AtiCalError(f"{where}: <{tag} Name=\"{name}\">: duplicated (each axis once)")
        text = _attr(where, el, "values")
        try:
            row = np.array([float(v) for v in text.split()])
        except ValueError:
            raise AtiCalError(f"{where}: {_tag(el)}: attribute 'values': expected 6 numbers, got {text!r}") from None
        if row.size != 6 or not np.isfinite(row).all():
            raise AtiCalError(f"{where}: {_tag(el)}: attribute 'values': expected 6 finite numbers, got {row.size}"
                              f" ({text.strip()!r})")
        mx = _number(where, el, "max", required=False, positive=True)
        scale = _number(where, el, "scale", positive=True) if with_scale else 1.0
        rows[name] = (row, math.inf if mx is None else mx, scale)
    missing = [n for n in AXIS_NAMES if n not in rows]
    if missing:
        raise AtiCalError(f"{where}: <Calibration>: missing <{tag}> element(s) for {', '.join(missing)}")
    return rows


def parse_ati_cal(text: str, path: str = "<string>") -> AtiCalFile:
    """Parse the text of an ATI ``.cal`` file (see the module docstring); ``path`` is used in error messages."""
    where = str(path)
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        line, col = exc.position
        raise AtiCalError(f"{where}: not well-formed XML (line {line}, column {col + 1}): {exc}") from None
    if root.tag != "FTSensor":
        raise AtiCalError(f"{where}: root element: expected <FTSensor>, got <{root.tag}>")
    serial = _attr(where, root, "Serial").strip()
    if not serial:
        raise AtiCalError(f"{where}: <FTSensor>: attribute 'Serial': empty")
    body = _attr(where, root, "BodyStyle")
    gauges = root.get("NumGages", "6")
    if gauges.strip() != "6":
        raise AtiCalError(f"{where}: <FTSensor>: attribute 'NumGages': expected 6, got {gauges!r}")
    cals = root.findall("Calibration")
    if len(cals) != 1:
        raise AtiCalError(f"{where}: <FTSensor>: expected exactly one <Calibration> element, got {len(cals)}")
    cal = cals[0]
    force_units, kf = _unit(where, cal, "ForceUnits", FORCE_UNITS)
    torque_units, kt = _unit(where, cal, "TorqueUnits", TORQUE_UNITS)
    gain = _number(where, cal, "GainMultiplier", required=False, positive=True)
    if gain is not None and gain != 1.0:
        raise AtiCalError(f"{where}: <Calibration>: attribute 'GainMultiplier': only 1 is supported, got {gain:g}")
    out_range = _number(where, cal, "OutputRange", required=False, positive=True)
    bipolar = cal.get("OutputBipolar", "True").strip().lower()
    if bipolar not in ("true", "false"):
        raise AtiCalError(f"{where}: <Calibration>: attribute 'OutputBipolar': expected True or False, "
                          f"got {cal.get('OutputBipolar')!r}")
    output_range_v = None if out_range is None else (out_range / 2.0 if bipolar == "true" else out_range)
    si = np.array([kf, kf, kf, kt, kt, kt])

    user = _axes(where, cal, "UserAxis", with_scale=False)
    if user is not None:
        C = np.array([user[n][0] for n in AXIS_NAMES]) * si[:, None]
        mx = np.array([user[n][1] for n in AXIS_NAMES]) * si
        source = "UserAxis"
    else:
        axes = _axes(where, cal, "Axis", with_scale=True)
        if axes is None:
            raise AtiCalError(f"{where}: <Calibration>: no <UserAxis> or <Axis> elements")
        B = np.array([axes[n][0] / axes[n][2] for n in AXIS_NAMES]) * si[:, None]
        mx = np.array([axes[n][1] for n in AXIS_NAMES]) * si
        bts = cal.findall("BasicTransform")
        if len(bts) > 1:
            raise AtiCalError(f"{where}: <Calibration>: more than one <BasicTransform>")
        if bts:
            _, kd = _unit(where, cal, "DistUnits", DIST_UNITS)
            bt = bts[0]
            d = [_number(where, bt, k) * kd for k in ("Dx", "Dy", "Dz")]
            r = [math.radians(_number(where, bt, k)) for k in ("Rx", "Ry", "Rz")]
            C = frame_transform_matrix(d + r) @ B
        else:
            C = B
        source = "Axis+BasicTransform"
    try:
        Calibration(matrix=C)  # shape, finiteness, invertibility
    except CalibrationError as exc:
        raise AtiCalError(f"{where}: <Calibration>: {exc}") from None
    return AtiCalFile(path=where, serial=serial, body_style=body, part_number=cal.get("PartNumber", ""),
                      cal_date=cal.get("CalDate", ""), force_units=force_units, torque_units=torque_units,
                      matrix=C, max_load=mx, output_range_v=output_range_v, source=source)


def read_ati_cal(path: str | Path) -> AtiCalFile:
    """Read and parse an ATI ``.cal`` file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise AtiCalError(f"{path}: cannot read: {getattr(exc, 'strerror', None) or exc}") from exc
    return parse_ati_cal(text, str(path))


# ------------------------------------------------------------------------------------------- config/loadcell.yaml
@dataclass(frozen=True)
class LoadcellConfig:
    """``config/loadcell.yaml`` validated: the calibration (with tool transform, sign, saturation limits, initial
    bias), the file it came from, and the node's processing options."""

    path: str
    cal_file: AtiCalFile
    calibration: Calibration
    viewer_decimation: int
    tare_window_s: float
    tare_settle_s: float
    home_tolerance: float


_KEYS = ("calibration_file", "tool_transform", "reaction", "gauge_range_v", "saturation_margin_v",
         "initial_bias_v", "viewer_decimation", "tare")
_TARE_KEYS = ("window_s", "settle_s", "home_tolerance")


def load_loadcell_config(path: str | Path | None = None) -> LoadcellConfig:
    """Read ``config/loadcell.yaml`` (or ``path``): every error names the file and the key (a ConfigError), or the
    calibration file and its element (an AtiCalError, also a ValueError)."""
    path = Path(path) if path else config_dir() / "loadcell.yaml"
    top = load_yaml(path)
    top.check_unknown(["loadcell"])
    s = top.section("loadcell")
    s.check_unknown(_KEYS)
    cal_name = s.string("calibration_file")
    cal_path = Path(cal_name)
    if not cal_path.is_absolute():
        cal_path = path.parent / cal_path
    if not cal_path.is_file():
        raise s.error("calibration_file", f"no such file {str(cal_path)!r}")
    cal_file = read_ati_cal(cal_path)
    tool = s.vector("tool_transform", 6, (0.0,) * 6)
    bias = s.vector("initial_bias_v", 6, (0.0,) * 6)
    rng = s.number("gauge_range_v", NI9239_RANGE_V, gt=0.0, le=NI9239_RANGE_V)
    margin = s.number("saturation_margin_v", 0.1, ge=0.0, lt=rng)
    try:
        calibration = cal_file.calibration(tool_transform=tool, reaction=s.boolean("reaction", True),
                                           gauge_range_v=rng, saturation_margin_v=margin, bias=bias)
    except CalibrationError as exc:
        raise ConfigError(f"{path}: loadcell: {exc}") from None
    tare = s.section("tare", optional=True)
    if tare is not None:
        tare.check_unknown(_TARE_KEYS)
    get = (lambda k, d, **kw: tare.number(k, d, **kw)) if tare is not None else (lambda k, d, **kw: d)
    return LoadcellConfig(path=str(path), cal_file=cal_file, calibration=calibration,
                          viewer_decimation=s.integer("viewer_decimation", 100, ge=1),
                          tare_window_s=get("window_s", 0.5, gt=0.0), tare_settle_s=get("settle_s", 0.5, ge=0.0),
                          home_tolerance=get("home_tolerance", 1e-6, gt=0.0))
