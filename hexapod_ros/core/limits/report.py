"""The safety check's verdict: the constraints, one :class:`ConstraintResult` each, the :class:`SafetyReport`
(paper, figure 4, "Check Constraints")."""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field

import numpy as np

__all__ = ["CONSTRAINTS", "UNSCALABLE", "SCALABLE", "TrajectoryError", "ConstraintResult", "SafetyReport"]

# name: (unit, what is limited)
CONSTRAINTS = {
    "time": ("s", "sample times strictly increasing"),
    "sample_rate": ("Hz", "slowest sample rate"),
    "start": ("m|rad", "first sample at the platform's current pose"),
    "continuity": ("m", "largest actuator length change between two samples"),
    "stroke": ("m", "actuator length within the stroke (limit switches)"),
    "speed": ("m/s", "actuator speed"),
    "acceleration": ("m/s^2", "actuator acceleration"),
    "motor_speed": ("rpm", "motor speed"),
    "thrust": ("N", "actuator axial force"),
    "ujoint_base": ("rad", "base (AB) U-joint angles"),
    "ujoint_platform": ("rad", "platform (CD) U-joint angles"),
    "clearance": ("m", "distance between the two yokes of a U-joint"),
}
#: constraints that a smaller amplitude can fix
SCALABLE = {"stroke", "speed", "acceleration", "motor_speed", "thrust", "ujoint_base", "ujoint_platform",
            "clearance", "continuity", "start"}

# constraints that no amplitude scale can fix (they do not depend on the poses' size)
UNSCALABLE = frozenset({"time", "sample_rate"})


class TrajectoryError(ValueError):
    """A trajectory that cannot be checked at all: wrong shape, non-finite values, too few samples."""


@dataclass
class ConstraintResult:
    """One constraint over the whole trajectory. ``margin`` > 0 means inside the limit (in the constraint's unit)."""

    name: str
    passed: bool
    worst: float
    limit: float
    margin: float
    unit: str
    index: int | None = None
    time_s: float | None = None
    where: str | None = None
    violations: int = 0
    first_violation_s: float | None = None
    advice: str = ""


@dataclass
class SafetyReport:
    passed: bool
    n_samples: int
    duration_s: float
    results: dict = field(default_factory=dict)
    max_amplitude_scale: float | None = None
    min_time_scale: float | None = None
    limits_digest: str = ""

    @property
    def failed(self) -> list:
        return [r for r in self.results.values() if not r.passed]

    def message(self) -> str:
        """One line for the operator: what failed, where, and what to change."""
        if self.passed:
            return f"safe: all {len(self.results)} constraints pass over {self.n_samples} samples"
        parts = []
        for r in self.failed:
            at = f" at t={r.time_s:.3f} s" if r.time_s is not None else ""
            wh = f" on {r.where}" if r.where else ""
            parts.append(f"{r.name} {_fmt(r.worst, r.unit)} vs limit {_fmt(r.limit, r.unit)}{wh}{at}")
        hint = []
        if self.max_amplitude_scale is not None:
            hint.append(f"scale the amplitude by at most {self.max_amplitude_scale:.3f}")
        if self.min_time_scale is not None:
            hint.append(f"or slow the motion down by a factor of {self.min_time_scale:.3f}")
        tips = "; ".join(filter(None, [r.advice for r in self.failed]))
        return ("REFUSED: " + "; ".join(parts) + (". To pass: " + " ".join(hint) if hint else "")
                + (f". {tips}" if tips else ""))

    def table(self) -> str:
        rows = [f"{'constraint':16s} {'result':6s} {'worst':>14s} {'limit':>14s} {'margin':>14s}  where / when"]
        for r in self.results.values():
            wh = " ".join(filter(None, [r.where or "", f"t={r.time_s:.3f} s" if r.time_s is not None else ""]))
            rows.append(f"{r.name:16s} {'pass' if r.passed else 'FAIL':6s} {_fmt(r.worst, r.unit):>14s} "
                        f"{_fmt(r.limit, r.unit):>14s} {_fmt(r.margin, r.unit):>14s}  {wh}")
        rows.append(self.message())
        return "\n".join(rows)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["message"] = self.message()
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), default=_json_default)


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(type(o))


def _fmt(v: float, unit: str) -> str:
    if v is None or not np.isfinite(v):
        return str(v)
    if unit == "rad":
        return f"{math.degrees(v):.2f} deg"
    if unit == "m":
        return f"{v * 1000:.2f} mm"
    return f"{v:.4g} {unit}"
