"""The steady state of a multisine experiment and the misfit of a model to it (:mod:`hexapod_ros.core.effects`,
step 1): the measured wrench averaged over its periods, its band-limited mean, the noise from the periods' scatter,
the noise-weighted chi^2 and the contract's relative residual."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hexapod_ros.core.twin import PeriodicCommand, TwinModel, simulate_period

__all__ = ["PeriodData", "period_data", "fit_points", "simulate_data", "sim_fit", "chi2_terms", "chi2",
           "residual_rel"]


@dataclass
class PeriodData:
    """One experiment's steady state: the command's period and the measured wrench averaged over its periods.

    ``t`` (Nw,) are the wrench samples' times from the start of a period; ``mean`` (Nw, 6) the measured average;
    ``scatter_sq`` and ``measured_sq`` (6,) the sums over every used sample of (period - mean)^2 and measured^2;
    ``t_fit`` / ``mean_fit`` the band-limited mean on a coarser grid (DC removed) and ``var_fit`` (6,) its noise
    variance per sample."""

    experiment_id: str
    command: PeriodicCommand
    t: np.ndarray
    mean: np.ndarray
    periods: int
    scatter_sq: np.ndarray
    measured_sq: np.ndarray
    t_fit: np.ndarray
    mean_fit: np.ndarray
    var_fit: np.ndarray
    dofs: tuple
    lines: np.ndarray
    period_spectra: np.ndarray  # (P, K, 6) spectra of each period at the fit bins (for coherence)


def _band_limited(x: np.ndarray, n_fit: int) -> np.ndarray:
    """x (Nw, ...) periodic -> its bins 1 .. n_fit/2 - 1 resampled on n_fit points (DC and Nyquist dropped)."""
    Nw = x.shape[0]
    X = np.fft.rfft(x, axis=0)
    Y = np.zeros((n_fit // 2 + 1,) + x.shape[1:], dtype=complex)
    k = min(n_fit // 2, Nw // 2 + 1)
    Y[1:k] = X[1:k]
    return np.fft.irfft(Y, n=n_fit, axis=0) * (n_fit / Nw)


def period_data(experiment_id: str, command: PeriodicCommand, periods_w: np.ndarray, t0: float, dofs, lines,
                n_fit: int | None = None) -> PeriodData:
    """Build :class:`PeriodData` from the wrench of the P whole periods ``periods_w`` (P, Nw, 6); ``t0`` s from
    the period's start to the first wrench sample (0 <= t0 < one wrench sample)."""
    W = np.asarray(periods_w, dtype=float)
    P, Nw, _ = W.shape
    if P < 2:
        raise ValueError(f"experiment {experiment_id}: {P} period: the noise needs at least 2")
    mean = W.mean(axis=0)
    dev = W - mean[None]
    T = command.period_s
    if n_fit is None:
        n_fit = fit_points(command, Nw)
    mean_fit = _band_limited(mean, n_fit)
    dev_fit = np.stack([_band_limited(d, n_fit) for d in dev])
    var_fit = (dev_fit ** 2).sum(axis=(0, 1)) / ((P - 1) * n_fit) / P
    var_fit = np.maximum(var_fit, 1e-12 * max(float(np.mean(mean_fit ** 2)), 1e-30))
    K = n_fit // 2
    spec = np.fft.rfft(W, axis=1)[:, :K] / Nw
    return PeriodData(experiment_id, command, t0 + np.arange(Nw) * T / Nw, mean, P, (dev ** 2).sum(axis=(0, 1)),
                      (W ** 2).sum(axis=(0, 1)), t0 + np.arange(n_fit) * T / n_fit, mean_fit, var_fit,
                      tuple(dofs), np.asarray(lines, dtype=int), spec)


def fit_points(command: PeriodicCommand, Nw: int, harmonics: int = 4) -> int:
    """Points per period of the fit grid: every bin up to ``harmonics`` times the highest line (even, <= Nw)."""
    k = max(64, harmonics * command.max_bin() + 8)
    n = 2 * k
    return int(min(n, Nw - (Nw % 2)))


def simulate_data(model: TwinModel, d: PeriodData, t=None) -> np.ndarray:
    """The model's steady state for experiment ``d`` (with its own extra delay, if the model has one) at times
    ``t`` (default: its wrench samples)."""
    return simulate_period(model.for_experiment(d.experiment_id), d.command, d.t if t is None else t)


def sim_fit(model: TwinModel, d: PeriodData) -> np.ndarray:
    """The model's steady state on the fit grid, its mean removed (as the band-limited measured mean)."""
    s = simulate_data(model, d, d.t_fit)
    return s - s.mean(axis=0)[None, :]


def chi2_terms(model: TwinModel, data: list) -> np.ndarray:
    """Noise-weighted residuals of the band-limited mean periods, one array (all experiments)."""
    out = [((d.mean_fit - sim_fit(model, d)) / np.sqrt(d.var_fit)[None, :]).ravel() for d in data]
    return np.concatenate(out)


def chi2(model: TwinModel, data: list) -> float:
    """The sum of the squared :func:`chi2_terms`."""
    r = chi2_terms(model, data)
    return float(r @ r)


def residual_rel(model: TwinModel, data: list) -> float:
    """The contract's ||measured - simulated|| / ||measured|| over every used sample of every experiment."""
    num = den = 0.0
    for d in data:
        s = simulate_data(model, d)
        num += d.periods * float(((d.mean - s) ** 2).sum()) + float(d.scatter_sq.sum())
        den += float(d.measured_sq.sum())
    return math.sqrt(num / den) if den > 0 else float("nan")
