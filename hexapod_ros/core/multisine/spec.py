"""What a multisine campaign excites: :class:`MultisineSpec` (DOFs, band, resolution, sample rate, periods,
realizations, ramps, spectrum, peaks), validated, and its harmonic lines (paper, "System Identification")."""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

import numpy as np

from hexapod_ros.contract import DOFS

__all__ = ["SPECTRA", "MultisineError", "MultisineSpec", "excited_lines", "relative_amplitudes"]

SPECTRA = ("flat_displacement", "flat_acceleration", "weighted")


class MultisineError(ValueError):
    """A multisine specification that cannot be built: the message says which value and why."""


@dataclass(frozen=True)
class MultisineSpec:
    """What to design. Frequencies in Hz, peaks of the displacement in m (translations) or rad (rotations).

    ``peak`` maps each excited DOF to its largest displacement over the realization's experiments; ``weights``
    (one positive number per excited line) is the relative displacement amplitude for ``spectrum="weighted"``.
    """

    dofs: tuple
    f_min: float = 0.4
    f_max: float = 2.35
    resolution: float = 0.05
    sample_rate: float = 1000.0
    periods: int = 10
    realizations: int = 2
    ramp_s: float = 1.0
    spectrum: str = "flat_displacement"
    weights: tuple | None = None
    peak: dict = field(default_factory=dict)
    seed: int = 0

    def __post_init__(self):
        object.__setattr__(self, "dofs", tuple(self.dofs))
        self.validate()

    @property
    def period_samples(self) -> int:
        return int(round(self.sample_rate / self.resolution))

    @property
    def f0(self) -> float:
        return self.sample_rate / self.period_samples

    @property
    def ramp_samples(self) -> int:
        return int(round(self.ramp_s * self.sample_rate))

    def validate(self) -> None:
        for name in ("f_min", "f_max", "resolution", "sample_rate", "ramp_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise MultisineError(f"{name}: expected a finite number, got {v!r}")
        if not self.dofs:
            raise MultisineError("dofs: no DOF selected")
        unknown = [d for d in self.dofs if d not in DOFS]
        if unknown:
            raise MultisineError(f"dofs: unknown DOF(s) {', '.join(map(str, unknown))} (use {', '.join(DOFS)})")
        if len(set(self.dofs)) != len(self.dofs):
            raise MultisineError(f"dofs: a DOF is listed twice in {list(self.dofs)}")
        if self.sample_rate <= 0 or self.resolution <= 0:
            raise MultisineError("sample_rate and resolution must be positive")
        n = self.sample_rate / self.resolution
        if abs(n - round(n)) > 1e-9 * n:
            raise MultisineError(f"resolution {self.resolution:g} Hz does not divide the period into whole samples at "
                                 f"{self.sample_rate:g} Hz (sample_rate / resolution = {n:.6g})")
        if self.f_min < 0:
            raise MultisineError(f"band: f_min {self.f_min:g} Hz is negative")
        if self.f_min > self.f_max:
            raise MultisineError(f"band: f_min {self.f_min:g} Hz is above f_max {self.f_max:g} Hz")
        if self.f_max >= self.sample_rate / 2:
            raise MultisineError(f"band: f_max {self.f_max:g} Hz is not below the Nyquist frequency "
                                 f"{self.sample_rate / 2:g} Hz")
        if self.f_max < self.resolution:
            raise MultisineError(f"band: f_max {self.f_max:g} Hz is below the resolution {self.resolution:g} Hz: "
                                 "no line to excite")
        if isinstance(self.periods, bool) or not isinstance(self.periods, numbers.Integral) or self.periods < 1:
            raise MultisineError(f"periods: expected a whole number >= 1, got {self.periods!r}")
        if (isinstance(self.realizations, bool) or not isinstance(self.realizations, numbers.Integral)
                or self.realizations < 1):
            raise MultisineError(f"realizations: expected a whole number >= 1, got {self.realizations!r}")
        if self.ramp_s < 0 or abs(self.ramp_s * self.sample_rate - round(self.ramp_s * self.sample_rate)) > 1e-6:
            raise MultisineError(f"ramp_s: {self.ramp_s:g} s is not a whole number of samples at "
                                 f"{self.sample_rate:g} Hz")
        if self.spectrum not in SPECTRA:
            raise MultisineError(f"spectrum: expected one of {', '.join(SPECTRA)}, got {self.spectrum!r}")
        lines = excited_lines(self)
        if lines.size == 0:
            raise MultisineError(f"band [{self.f_min:g}, {self.f_max:g}] Hz holds no line of the "
                                 f"{self.resolution:g} Hz grid")
        if self.spectrum != "weighted" and self.weights is not None:
            raise MultisineError(f"weights: only used with spectrum 'weighted', not {self.spectrum!r}")
        if self.spectrum == "weighted":
            w = np.asarray(self.weights if self.weights is not None else [], dtype=float)
            if w.shape != lines.shape or not np.isfinite(w).all() or (w <= 0).any():
                raise MultisineError(f"weights: expected {lines.size} positive numbers (one per excited line), "
                                     f"got {None if self.weights is None else list(self.weights)}")
        for d in self.dofs:
            v = self.peak.get(d)
            if v is None or isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise MultisineError(f"peak.{d}: expected a positive peak displacement, got {v!r}")
        extra = set(self.peak) - set(self.dofs)
        if extra:
            raise MultisineError(f"peak: DOF(s) {', '.join(sorted(extra))} are not among the excited dofs")


def excited_lines(spec: MultisineSpec) -> np.ndarray:
    """Harmonic indices k of f0 within [f_min, f_max] (k >= 1)."""
    f0 = spec.sample_rate / round(spec.sample_rate / spec.resolution)
    k0 = max(1, math.ceil(spec.f_min / f0 - 1e-9))
    k1 = math.floor(spec.f_max / f0 + 1e-9)
    return np.arange(k0, k1 + 1)


def relative_amplitudes(spec: MultisineSpec, lines: np.ndarray) -> np.ndarray:
    """Displacement amplitude of each line, largest 1: flat, 1/omega^2 (flat acceleration) or the user's weights."""
    if spec.spectrum == "flat_displacement":
        a = np.ones(lines.size)
    elif spec.spectrum == "flat_acceleration":
        a = (lines[0] / lines.astype(float)) ** 2
    else:
        a = np.asarray(spec.weights, dtype=float)
    return a / a.max()
