"""The Part A safety check of every experiment of a multisine design, and the largest amplitude scale that passes.

numpy core (no rclpy). :func:`largest_passing_scale` searches the largest s >= 0 such that
``check_trajectory(hexapod, t, s * poses, ...)`` passes, to a relative tolerance, by a safeguarded secant on the
reports' margins (which are close to linear in s) from the checks at s = 1 and s = 0. It assumes that passing is
monotone in s (a smaller motion about home is never less safe), which holds for every amplitude-driven constraint
of the check. Each check of a 202,000-pose experiment costs about 0.15 s; a search takes about 4 to 7 checks
(plain bisection from a doubling bracket would take 12 to 16).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from hexapod_ros.core.limits import SafetyReport, check_trajectory
from hexapod_ros.core.multisine import Design, experiment_signal

__all__ = ["UNSCALABLE", "ScaleSearch", "margin_of", "search_scale", "largest_passing_scale", "ExperimentCheck",
           "DesignCheck", "check_design"]

# constraints that no amplitude scale can fix (they do not depend on the poses' size)
UNSCALABLE = frozenset({"time", "sample_rate"})


@dataclass
class ScaleSearch:
    """Result of :func:`search_scale`: ``scale`` passes (0 if none does), ``capped`` when ``max_scale`` passed
    (the true largest scale is larger), ``checks`` the number of trajectory checks run, ``reason`` why the
    search stopped early (a constraint no scale fixes)."""

    scale: float
    capped: bool = False
    checks: int = 0
    reason: str = ""


def margin_of(report: SafetyReport) -> float:
    """The report's smallest margin relative to its limit over the amplitude-driven constraints: >= 0 when they
    all pass, < 0 when one fails. Each margin is close to linear in the amplitude scale (lengths, rates, forces and
    angles move in proportion to a small motion), which is what lets :func:`search_scale` interpolate."""
    vals = [r.margin / (abs(r.limit) if r.limit else 1.0) for r in report.results.values()
            if r.name not in UNSCALABLE and r.margin is not None and math.isfinite(r.margin)]
    return min(vals) if vals else math.inf


def _first_root(ra: SafetyReport, rb: SafetyReport, sa: float, sb: float) -> float:
    """The smallest scale at which a constraint's margin, interpolated linearly between the reports at ``sa`` and
    ``sb`` (each constraint on its own, in its own unit), reaches zero; NaN if no margin decreases."""
    roots = []
    for name, a in ra.results.items():
        b = rb.results.get(name)
        if name in UNSCALABLE or b is None or a.margin is None or b.margin is None:
            continue
        ma, mb = float(a.margin), float(b.margin)
        if math.isfinite(ma) and math.isfinite(mb) and mb < ma:
            roots.append(sa + (sb - sa) * ma / (ma - mb))
    return min(roots) if roots else math.nan


def search_scale(hexapod, t, poses, check_kwargs=None, tol: float = 1e-3, *, max_scale: float = 64.0,
                 min_scale: float = 1e-6, guess: float | None = None,
                 known: dict | None = None) -> ScaleSearch:
    """The largest amplitude scale that passes, with the details (see :func:`largest_passing_scale`).

    A safeguarded secant between the largest passing and the smallest failing scale found so far (or, while none
    fails, extrapolating from the two largest passing ones): each step checks the smallest scale at which one
    constraint's margin, interpolated linearly, reaches zero, kept at least ``tol / 2`` (relative)
    inside the bracket so that the bracket closes, and falls back to bisection (or to doubling while no failing
    scale is known) when the interpolation is of no use. Pass or fail is always the check's own verdict.
    Typically 4 to 7 checks. ``known`` maps scales already checked to their :class:`SafetyReport`, e.g.
    ``{1.0: report}``; ``guess`` is the first scale tried after 0 and 1.
    """
    kw = dict(check_kwargs or {})
    kw.pop("advise", None)
    P = np.asarray(poses, dtype=float)
    reports: dict = {float(k): v for k, v in (known or {}).items()}
    n_checks = [0]

    def check(s: float) -> SafetyReport:
        if s not in reports:
            n_checks[0] += 1
            reports[s] = check_trajectory(hexapod, t, s * P, advise=False, **kw)
        return reports[s]

    def done(scale, capped=False, reason=""):
        return ScaleSearch(float(scale), capped, n_checks[0], reason)

    first = check(min(1.0, max_scale))
    if not first.passed:
        fixed = sorted({r.name for r in first.failed} & UNSCALABLE)
        if fixed:
            return done(0.0, reason=f"{', '.join(fixed)} fails at any amplitude")
    rest = check(0.0)
    if not rest.passed:
        return done(0.0, reason="fails even at rest (scale 0)")
    # bracket: lo passes, hi fails (None while no failing scale is known); g the margins
    passing = sorted(s for s, r in reports.items() if r.passed)
    failing = sorted(s for s, r in reports.items() if not r.passed)
    lo = passing[-1]
    hi = failing[0] if failing else None
    prev = passing[-2] if len(passing) > 1 else None  # a second passing point to extrapolate from
    candidate = float(guess) if guess is not None and guess > 0 and math.isfinite(guess) else None
    stuck = 0  # consecutive steps that moved the same end of the bracket
    last_side = None
    for _ in range(60):
        if hi is None and lo >= max_scale:
            return done(max_scale, capped=True)
        if hi is not None and hi - lo <= tol * hi:
            return done(lo)
        if candidate is None:
            if hi is not None:
                c = _first_root(reports[lo], reports[hi], lo, hi)
                if stuck >= 3 or not math.isfinite(c):
                    c = 0.5 * (lo + hi)  # the interpolation keeps landing on one side: bisect
                gap = 0.5 * tol * hi
                c = min(max(c, lo + gap), hi - gap) if hi - lo > 2 * gap else 0.5 * (lo + hi)
            else:
                c = _first_root(reports[prev], reports[lo], prev, lo) if prev is not None else math.nan
                if not math.isfinite(c) or c <= lo:
                    c = 2.0 * lo if lo > 0 else 1.0
                # overshoot a little so that the step most likely brackets the root
                c = min(max(c * (1.0 + 2.0 * tol), lo * (1.0 + tol)), max_scale)
        else:
            c = min(candidate, max_scale) if hi is None else min(max(candidate, lo), hi)
            candidate = None
            if c == lo or c == hi:
                continue
        if check(c).passed:
            prev, lo = lo, c
            side = "lo"
        else:
            hi = c
            side = "hi"
        stuck = stuck + 1 if side == last_side else 0
        last_side = side
    return done(lo)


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
