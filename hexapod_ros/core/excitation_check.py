"""The Part A safety check of every experiment of a multisine design, and the largest amplitude scale that passes.

numpy core (no rclpy). :func:`largest_passing_scale` finds the largest s >= 0 such that
``check_trajectory(hexapod, t, s * poses, ...)`` passes, with :func:`hexapod_ros.core.limits.search_scale` (a
safeguarded secant on the reports' margins, about 4 to 7 checks), the same search that a failing report's advice
uses.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

from hexapod_ros.core.limits import (UNSCALABLE, ScaleSearch, SafetyReport, check_trajectory, margin_of,  # noqa: F401
                                     search_scale)
from hexapod_ros.core.multisine import Design, experiment_signal

__all__ = ["UNSCALABLE", "ScaleSearch", "margin_of", "search_scale", "largest_passing_scale", "ExperimentCheck",
           "DesignCheck", "check_design"]

def largest_passing_scale(hexapod, t, poses, check_kwargs=None, tol: float = 1e-3, **options) -> float:
    """The largest amplitude scale s >= 0 (to relative ``tol``) such that ``check_trajectory(hexapod, t,
    s * poses, **check_kwargs)`` passes; capped at ``max_scale`` (64); 0 when no scale passes (a too slow sample
    rate, or a motion that fails even when tiny). ``options`` as for :func:`search_scale`."""
    return search_scale(hexapod, t, poses, check_kwargs, tol, **options).scale


@dataclass
class ExperimentCheck:
    """One experiment: its report at the designed amplitude and the largest scale that passes."""

    experiment: int
    report: SafetyReport
    scale: float
    capped: bool = False
    checks: int = 0
    seconds: float = 0.0

    @property
    def passed(self) -> bool:
        return bool(self.report.passed)

    def __iter__(self):  # (report, scale), as in ``for report, scale in design_check.experiments``
        return iter((self.report, self.scale))


@dataclass
class DesignCheck:
    """Every experiment's check; ``largest_scale`` the smallest of the experiments' largest passing scales."""

    experiments: list = field(default_factory=list)
    clearance: bool = False
    datum_in_platform: tuple = (0.0,) * 6
    payload_mass: float = 0.0
    hexapod_digest: str = ""
    setup: str | None = None

    @property
    def passed(self) -> bool:
        return all(x.passed for x in self.experiments)

    @property
    def largest_scale(self) -> float:
        return min(x.scale for x in self.experiments) if self.experiments else math.inf

    @property
    def capped(self) -> bool:
        """True when every experiment passed the largest scale tried (the campaign's scale is at least that)."""
        return all(x.capped for x in self.experiments)

    @property
    def failed(self) -> list:
        return [x for x in self.experiments if not x.passed]

    def summary(self) -> dict:
        return {"passed": self.passed, "max_amplitude_scale": float(self.largest_scale),
                "scale_capped": bool(self.capped), "clearance": bool(self.clearance), "setup": self.setup,
                "datum_in_platform": [float(v) for v in self.datum_in_platform],
                "payload_mass_kg": float(self.payload_mass), "hexapod_digest": self.hexapod_digest,
                "failed_experiments": [x.experiment for x in self.failed]}


def check_design(hexapod, design: Design, datum_in_platform=(0.0,) * 6, payload=None, clearance_table=None, *,
                 tol: float = 1e-3, max_scale: float = 64.0, progress=None) -> DesignCheck:
    """Check every experiment of ``design`` (ramps included) and find each one's largest passing scale.

    A failing report gets ``max_amplitude_scale`` set to that scale (None if no scale passes), so that its
    ``message()`` says what to change. ``progress(i, experiment_check)`` is called after each experiment.
    """
    kw = dict(datum_in_platform=tuple(float(v) for v in datum_in_platform), payload=payload,
              clearance_table=clearance_table)
    out = DesignCheck(clearance=clearance_table is not None, datum_in_platform=kw["datum_in_platform"],
                      payload_mass=float(payload.mass) if payload is not None else 0.0,
                      hexapod_digest=hexapod.digest())
    for i in range(design.n_experiments):
        t0 = time.perf_counter()
        t, poses, _ = experiment_signal(design, i)
        report = check_trajectory(hexapod, t, poses, advise=False, **kw)
        res = search_scale(hexapod, t, poses, kw, tol, max_scale=max_scale, known={1.0: report})
        if not report.passed:
            report.max_amplitude_scale = res.scale if res.scale > 0 else None
        ec = ExperimentCheck(i, report, res.scale, res.capped, res.checks + 1, time.perf_counter() - t0)
        out.experiments.append(ec)
        if progress is not None:
            progress(i, ec)
    return out
