"""Greedy forward selection of effects (:mod:`hexapod_ros.core.effects`, step 3) and the findings it reports."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hexapod_ros.core.effects.base import Term, model_of
from hexapod_ros.core.effects.catalogue import CATALOGUE, PREFERENCE
from hexapod_ros.core.effects.fit import fit, screen
from hexapod_ros.core.effects.residuals import phase_slope
from hexapod_ros.core.effects.steady_state import chi2, residual_rel
from hexapod_ros.core.twin import TwinModel

__all__ = ["Finding", "Diagnosis", "diagnose", "evidence"]


@dataclass
class Finding:
    effect: str
    parameters: dict
    uncertainty: dict
    residual_rel_before: float
    residual_rel_after: float
    gain: float
    evidence: str
    delta_chi2: float
    n_parameters: int

    def to_dict(self) -> dict:
        return {"effect": self.effect, "parameters": self.parameters,
                "residual_rel_before": self.residual_rel_before, "residual_rel_after": self.residual_rel_after,
                "gain": self.gain, "evidence": self.evidence, "uncertainty": self.uncertainty,
                "delta_chi2": self.delta_chi2, "n_parameters": self.n_parameters}


@dataclass
class Diagnosis:
    baseline_residual_rel: float
    extended_residual_rel: float
    findings: list
    model: TwinModel  # the extended model
    base: TwinModel
    chi2_baseline: float
    chi2_extended: float
    n_residuals: int
    rejected: list  # (effect, delta_chi2, threshold) of the candidates not accepted in the last round
    terms: list

    def effects(self) -> dict:
        """{effect name: contract parameters} of the accepted findings (a model file's ``effects``)."""
        return {f.effect: f.parameters for f in self.findings}


def diagnose(base: TwinModel, data: list, *, candidates=None, min_gain: float = 0.01,
             min_residual_gain: float = 0.001, max_effects: int = 4, progress=None) -> Diagnosis:
    """Greedy forward selection of effects (package docstring, step 3). ``candidates``: names from
    :data:`~hexapod_ros.core.effects.catalogue.CATALOGUE` (default all); at most ``max_effects`` are accepted.
    ``progress(message)`` reports each fit."""
    names = list(candidates) if candidates is not None else list(PREFERENCE)
    for n in names:
        if n not in CATALOGUE:
            raise ValueError(f"unknown effect {n!r}; the catalogue has {sorted(CATALOGUE)}")
    if not data:
        raise ValueError("no experiment to diagnose")
    n_res = sum(d.mean_fit.size for d in data)
    ln_n = math.log(n_res)
    terms: list = []
    c2_now = chi2(base, data)
    c2_base = c2_now
    rr_base = residual_rel(base, data)
    rr_now = rr_base
    findings, rejected = [], []
    while len(terms) < max_effects:
        trials = []
        for name in names:
            if any(t.effect.name == name for t in terms):
                continue
            trial = screen(name, base, data, terms)
            if trial is None:
                continue
            trials.append(trial)
            if progress is not None:
                progress(f"round {len(terms) + 1}: {name} chi2 {c2_now:.6g} -> {trial[2]:.6g}")
        if not trials:
            break
        # the lowest information criterion; a load coupling only over a constant gain if the load-dependent
        # part is itself significant (the axial load varied enough to tell them apart)
        best = min(trials, key=lambda tr: (tr[2] + tr[3] * ln_n, PREFERENCE.index(tr[0])))
        if best[0] == "loadcell_load_coupling" and not any(t.effect.name == "loadcell_gain" for t in terms):
            gain_xy = screen("loadcell_gain", base, data, terms, only=(0, 1))
            gain = next((tr for tr in trials if tr[0] == "loadcell_gain"), None)
            if gain_xy is not None and gain is not None and gain_xy[2] - best[2] < 2 * ln_n:
                best = gain
        name, fitted, c2, q = best
        drop = c2_now - c2
        threshold = q * ln_n
        rejected = [(tr[0], c2_now - tr[2], tr[3] * ln_n) for tr in trials if tr is not best]
        excess = c2_now - n_res  # the misfit beyond what the noise explains
        if drop <= threshold or drop < min_gain * max(excess, 0.0):
            rejected.append((name, drop, threshold))
            break
        # joint refit of everything accepted so far with the newcomer
        others = [t for t in terms if t.effect.name not in {f.effect.name for f in fitted}]
        all_terms = others + fitted
        refit, c2_joint, _ = fit(base, data, [], all_terms, max_nfev=80)
        if c2_joint > c2:  # the joint fit must not be worse than the screening fit
            refit, c2_joint = all_terms, chi2(model_of(base, all_terms), data)
        model = model_of(base, refit)
        rr_after = residual_rel(model, data)
        gain = 1.0 - rr_after / rr_now if rr_now > 0 else 0.0
        if gain < min_residual_gain:  # significant but immaterial (a 0.1 % gain on a noise-free fake)
            rejected.append((name, drop, threshold))
            break
        terms = refit
        findings.append((name, rr_now, rr_after, gain, c2_now - c2_joint, q))
        c2_now, rr_now = c2_joint, rr_after
    model = model_of(base, terms)
    out = []
    for (name, before, after, gain, dchi, q) in findings:
        t = next(t for t in terms if t.effect.name == name)
        params, unc = t.effect.parameters_json(t.theta, t.std, t.mask)
        out.append(Finding(name, params, unc, before, after, gain, evidence(t, base, model, data), dchi, q))
    return Diagnosis(rr_base, rr_now, out, model, base, c2_base, c2_now, n_res, rejected, terms)


def evidence(term: Term, base: TwinModel, model: TwinModel, data: list) -> str:
    """One sentence a person can check in the data and the plots (the term's effect writes it, given the
    baseline's phase slopes and their steepest informative channel)."""
    slopes = phase_slope(base, data)
    informative = [c for c in range(6) if np.isfinite(slopes[c][0])]
    best = max(informative, key=lambda c: abs(slopes[c][0])) if informative else 0
    return term.effect.evidence(term, base, model, data, slopes, best)
