"""Least-squares fitting of effects on the steady state (:mod:`hexapod_ros.core.effects`, steps 2 and 3): the
free parameters packed for the optimiser, their covariance from the Jacobian, and the screening fit of one
candidate on top of the accepted ones."""
from __future__ import annotations

import numpy as np
from scipy import optimize

from hexapod_ros.core.effects.base import Term, model_of
from hexapod_ros.core.effects.catalogue import CATALOGUE
from hexapod_ros.core.effects.steady_state import chi2, chi2_terms
from hexapod_ros.core.twin import TwinModel

__all__ = ["fit", "screen"]


def _pack(terms: list) -> tuple:
    x0, lo, hi, sc = [], [], [], []
    for t in terms:
        e = t.effect
        for k in np.flatnonzero(t.mask):
            x0.append(t.theta[k])
            lo.append(e.lower[k])
            hi.append(e.upper[k])
            sc.append(e.scale[k])
    return np.array(x0), np.array(lo), np.array(hi), np.array(sc)


def _unpack(terms: list, x: np.ndarray) -> list:
    out, i = [], 0
    for t in terms:
        th = t.theta.copy()
        idx = np.flatnonzero(t.mask)
        th[idx] = x[i:i + idx.size]
        i += idx.size
        out.append(Term(t.effect, th, t.mask.copy(), t.std))
    return out


def fit(base: TwinModel, data: list, fixed: list, free: list, max_nfev: int = 60) -> tuple[list, float, np.ndarray]:
    """Least squares of the ``free`` terms' parameters with ``fixed`` held; returns (terms, chi2, std)."""
    x0, lo, hi, sc = _pack(free)
    if x0.size == 0:
        return free, chi2(model_of(base, fixed + free), data), np.zeros(0)
    x0 = np.clip(x0, lo + 0.05 * sc, hi - 0.05 * sc)  # off the bounds: the trust region would crawl along them

    def res(x):
        return chi2_terms(model_of(base, fixed + _unpack(free, x)), data)

    sol = optimize.least_squares(res, x0, bounds=(lo, hi), x_scale=sc, method="trf", max_nfev=max_nfev,
                                 diff_step=1e-6, xtol=1e-10, ftol=1e-10)
    terms = _unpack(free, sol.x)
    c2 = float(sol.fun @ sol.fun)
    try:
        J = sol.jac
        cov = np.linalg.pinv(J.T @ J)
        # the residuals are noise-weighted: cov is the parameters' covariance, scaled by the reduced chi^2 when
        # the model does not fit to the noise (unmodelled effects inflate the uncertainty honestly)
        dof = max(1, sol.fun.size - sol.x.size)
        cov *= max(1.0, c2 / dof)
        std = np.sqrt(np.clip(np.diag(cov), 0, None))
    except (np.linalg.LinAlgError, ValueError):
        std = np.full(sol.x.size, np.nan)
    i = 0
    for t in terms:
        n = int(t.mask.sum())
        full = np.full(t.effect.size, np.nan)
        full[t.mask] = std[i:i + n]
        t.std = full
        i += n
    return terms, c2, std


def screen(name: str, base: TwinModel, data: list, terms: list, only=None):
    """Fit effect ``name`` on top of the accepted ``terms``: (name, fitted terms, chi2, q) or None when the data
    cannot determine any of its parameters. ``only`` restricts to some parameters (the effect's
    :meth:`~hexapod_ros.core.effects.base.Effect.screen_split` says which accepted terms are refitted with it)."""
    e = CATALOGUE[name].for_data(data, terms)
    if e is None:
        return None
    mask = e.determinable(base, data, terms)
    if only is not None:
        keep = np.zeros_like(mask)
        keep[list(only)] = True
        mask &= keep
    if not mask.any():
        return None
    cand = Term(e, e.start(base, data, terms), mask)
    fixed, free = e.screen_split(terms, cand)
    fitted, c2, _ = fit(base, data, fixed, free)
    return name, fitted, c2, int(mask.sum())
