"""The six-axis load cell's calibration: gauge voltages <-> the wrench of CONTRACT.md's ``/loadcell/wrench``.

An ATI transducer (the paper's Omega 160) has six strain-gauge channels; its calibration matrix ``C`` (6 x 6, from the
``.cal`` file, :mod:`hexapod_ros.io.ati_cal`) maps biased gauge voltages to the load applied *to the sensor* by the
tool side, ``[fx fy fz tx ty tz]`` about the sensor's reporting origin in its axes. The full chain applied here is

    W = s X C (V - bias)          (one 6 x 6 "working matrix" K = s X C, numpy rows: W = (V - bias) @ K.T)

- ``C``: the calibration, converted to SI (N and N m per volt) by the parser;
- ``X``: the *tool transform*, which moves the reporting frame to the ``load_cell`` frame given as the pose
  ``[x, y, z, roll, pitch, yaw]`` (m, rad, R = Rz Ry Rx as in eq. 5 of the paper) of ``load_cell`` in the sensor's
  reporting frame: ``f' = R^T f``, ``tau' = R^T (tau - d x f)``. ATI's own tool transforms (displacement first, then
  rotations about x, y, z in that order) are the same thing once the angles are in radians;
- ``s``: -1 when ``reaction`` is true (the default): the contract wants the force the cell exerts on the payload,
  the reaction of what ATI reports (the load the payload applies to the cell); +1 otherwise;
- ``bias``: the gauge voltages at the tare (at home, at rest): :meth:`Calibration.tared`.

:meth:`Calibration.volts` is the exact inverse (the fake DAQ uses it to turn a simulated wrench into gauge voltages).
:meth:`Calibration.saturated` flags samples whose gauge voltage is within ``saturation_margin_v`` of the gauge
range (the NI 9239 reads +-10 V; an ATI transducer's output range may be smaller); a saturated gauge invalidates
all six channels of that sample, since every channel mixes every gauge.

numpy only; nothing here knows about files or ROS.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from hexapod_ros.contract import GAUGE_CHANNELS, WRENCH_CHANNELS, WRENCH_UNITS  # re-exported

__all__ = ["Calibration", "CalibrationError", "frame_transform_matrix", "rotation_rzyx", "NI9239_RANGE_V",
           "GAUGE_CHANNELS", "WRENCH_CHANNELS", "WRENCH_UNITS"]

NI9239_RANGE_V = 10.0


class CalibrationError(ValueError):
    """A calibration that cannot be used: wrong shape, not finite, singular, bad ranges."""


def rotation_rzyx(rpy) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (eq. 5 of the paper) of three angles in radians."""
    r, p, y = (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def frame_transform_matrix(pose) -> np.ndarray:
    """6 x 6 X with ``W_new = X @ W_old`` when the reporting frame moves to ``pose`` = ``[x, y, z, roll, pitch, yaw]``
    (m, rad) given in the old frame: ``f' = R^T f``, ``tau' = R^T (tau - d x f)``."""
    pose = np.asarray(pose, dtype=float)
    if pose.shape != (6,) or not np.isfinite(pose).all():
        raise CalibrationError(f"tool transform: expected 6 finite numbers [x, y, z, roll, pitch, yaw], got {pose!r}")
    R = rotation_rzyx(pose[3:])
    d = pose[:3]
    S = np.array([[0.0, -d[2], d[1]], [d[2], 0.0, -d[0]], [-d[1], d[0], 0.0]])
    X = np.zeros((6, 6))
    X[:3, :3] = R.T
    X[3:, 3:] = R.T
    X[3:, :3] = -R.T @ S
    return X


def _vector(name, value, n=6, default=None, allow_inf=False) -> np.ndarray:
    a = np.asarray(default if value is None else value, dtype=float)
    ok = ~np.isnan(a) if allow_inf else np.isfinite(a)
    if a.shape != (n,) or not ok.all():
        raise CalibrationError(f"{name}: expected {n} {'numbers' if allow_inf else 'finite numbers'}, got {value!r}")
    return a


@dataclass(frozen=True)
class Calibration:
    """One transducer's calibration (SI), tool transform, sign convention, bias and saturation limits.

    ``matrix``: C (6 x 6), gauge volts -> [fx fy fz tx ty tz] in N and N m, applied to the sensor.
    ``max_load``: the rated range of each axis (N, N m; inf when unknown), for :meth:`over_range`.
    ``gauge_range_v``: the gauge voltage that saturates (the smaller of the DAQ's and the transducer's ranges).
    """

    matrix: np.ndarray
    serial: str = ""
    max_load: np.ndarray = field(default_factory=lambda: np.full(6, np.inf))
    gauge_range_v: float = NI9239_RANGE_V
    saturation_margin_v: float = 0.1
    tool_transform: np.ndarray = field(default_factory=lambda: np.zeros(6))
    reaction: bool = True
    bias: np.ndarray = field(default_factory=lambda: np.zeros(6))

    def __post_init__(self):
        C = np.asarray(self.matrix, dtype=float)
        if C.shape != (6, 6) or not np.isfinite(C).all():
            raise CalibrationError(f"calibration matrix: expected 6 x 6 finite numbers, got shape {C.shape}")
        cond = np.linalg.cond(C)
        if not np.isfinite(cond) or cond > 1e8:
            raise CalibrationError(f"calibration matrix is singular or nearly so (condition number {cond:.3g})")
        object.__setattr__(self, "matrix", C)
        object.__setattr__(self, "max_load", _vector("max_load", self.max_load, allow_inf=True))
        if (self.max_load <= 0).any():
            raise CalibrationError(f"max_load: every axis range must be > 0, got {self.max_load.tolist()}")
        object.__setattr__(self, "tool_transform", _vector("tool_transform", self.tool_transform))
        object.__setattr__(self, "bias", _vector("bias", self.bias))
        for name in ("gauge_range_v", "saturation_margin_v"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v < 0:
                raise CalibrationError(f"{name}: expected a finite number >= 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        if self.gauge_range_v <= 0 or self.saturation_margin_v >= self.gauge_range_v:
            raise CalibrationError(f"saturation_margin_v ({self.saturation_margin_v}) must be smaller than "
                                   f"gauge_range_v ({self.gauge_range_v}), which must be > 0")
        K = (-1.0 if self.reaction else 1.0) * frame_transform_matrix(self.tool_transform) @ C
        object.__setattr__(self, "_K", K)
        object.__setattr__(self, "_K_inv", np.linalg.inv(K))

    # ------------------------------------------------------------------------------------------- conversions
    @property
    def working_matrix(self) -> np.ndarray:
        """K = s X C: W = K (V - bias), everything included but the bias."""
        return self._K.copy()

    def wrench(self, volts) -> np.ndarray:
        """The wrench (n, 6) in the ``load_cell`` frame (contract sign) of gauge voltages (n, 6) or (6,)."""
        V = np.asarray(volts, dtype=float)
        return (V - self.bias) @ self._K.T

    def volts(self, wrench, bias=None) -> np.ndarray:
        """The gauge voltages that read ``wrench`` (n, 6) or (6,): the exact inverse of :meth:`wrench`
        (with ``bias`` instead of the calibration's own when given)."""
        W = np.asarray(wrench, dtype=float)
        b = self.bias if bias is None else _vector("bias", bias)
        return W @ self._K_inv.T + b

    # ---------------------------------------------------------------------------------------------- tare
    def tared(self, volts_at_rest) -> "Calibration":
        """A copy whose bias is the mean of gauge voltages (n, 6) sampled at rest (at home): it then reads 0 there."""
        V = np.asarray(volts_at_rest, dtype=float)
        if V.ndim != 2 or V.shape[1] != 6 or V.shape[0] < 1:
            raise CalibrationError(f"tare: expected (n >= 1, 6) gauge voltages, got shape {V.shape}")
        if not np.isfinite(V).all():
            raise CalibrationError("tare: the samples at rest contain non-finite voltages")
        return replace(self, bias=V.mean(axis=0))

    def with_bias(self, bias) -> "Calibration":
        return replace(self, bias=_vector("bias", bias))

    # ---------------------------------------------------------------------------------------- saturation
    @property
    def saturation_threshold_v(self) -> float:
        return self.gauge_range_v - self.saturation_margin_v

    def saturated(self, volts) -> np.ndarray:
        """Boolean (n, 6): gauge j of sample i is at or beyond ``gauge_range_v - saturation_margin_v`` (or not
        finite). A sample with any saturated gauge has all six wrench channels invalid."""
        V = np.asarray(volts, dtype=float)
        return ~(np.abs(V) < self.saturation_threshold_v)

    def over_range(self, volts) -> np.ndarray:
        """Boolean (n, 6): the load on the sensor, ``C (V - bias)`` in its own reporting frame, is beyond the
        transducer's rated range (``max_load``) on that axis. (Tared: the load at the tare is not known.)"""
        V = np.asarray(volts, dtype=float)
        return np.abs((V - self.bias) @ self.matrix.T) > self.max_load
