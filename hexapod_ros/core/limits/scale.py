"""The largest amplitude scale at which a trajectory passes the safety check: a safeguarded secant on the
constraints' margins (:func:`search_scale`)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hexapod_ros.core.limits.evaluate import evaluate_trajectory
from hexapod_ros.core.limits.report import UNSCALABLE, SafetyReport

__all__ = ["ScaleSearch", "margin_of", "search_scale"]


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
                 known: dict | None = None, center=None) -> ScaleSearch:
    """The largest amplitude scale that passes, with the details (see :func:`largest_passing_scale`).

    A safeguarded secant between the largest passing and the smallest failing scale found so far (or, while none
    fails, extrapolating from the two largest passing ones): each step checks the smallest scale at which one
    constraint's margin, interpolated linearly, reaches zero, kept at least ``tol / 2`` (relative)
    inside the bracket so that the bracket closes, and falls back to bisection (or to doubling while no failing
    scale is known) when the interpolation is of no use. Pass or fail is always the check's own verdict.
    Typically 4 to 7 checks. ``known`` maps scales already checked to their :class:`SafetyReport`, e.g.
    ``{1.0: report}``; ``guess`` is the first scale tried after 0 and 1. The motion is scaled about ``center``
    (default home): ``center + s * (poses - center)``.
    """
    kw = dict(check_kwargs or {})
    kw.pop("advise", None)
    P = np.asarray(poses, dtype=float)
    C = np.zeros(6) if center is None else np.asarray(center, dtype=float).reshape(6)
    reports: dict = {float(k): v for k, v in (known or {}).items()}
    n_checks = [0]

    def check(s: float) -> SafetyReport:
        if s not in reports:
            n_checks[0] += 1
            reports[s] = evaluate_trajectory(hexapod, t, C + s * (P - C), **kw)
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
