"""Multisine signals and their phases (paper, eq. 10): one period by inverse FFT, crest factors, Schroeder's and
random phases, and the phases of the full random orthogonal structure (Pintelon and Schoukens 2012)."""
from __future__ import annotations

import numpy as np

__all__ = ["multisine", "crest_factor", "schroeder_phases", "random_phases", "experiment_phases",
           "realization_crest_factors"]


def multisine(amplitudes, phases, lines, n: int) -> np.ndarray:
    """One period, ``n`` samples, of sum_k amplitudes_k cos(2 pi k t / n + phases_k), for any leading shape."""
    amplitudes = np.asarray(amplitudes, dtype=float)
    phases = np.asarray(phases, dtype=float)
    shape = np.broadcast_shapes(amplitudes.shape, phases.shape)
    X = np.zeros(shape[:-1] + (n // 2 + 1,), dtype=complex)
    X[..., lines] = 0.5 * n * amplitudes * np.exp(1j * phases)
    return np.fft.irfft(X, n=n, axis=-1)


def crest_factor(x, axis: int = -1) -> np.ndarray:
    """max |x| / rms(x) along ``axis`` (sqrt 2 for a single sine)."""
    x = np.asarray(x, dtype=float)
    return np.abs(x).max(axis=axis) / np.sqrt(np.mean(x * x, axis=axis))


def schroeder_phases(amplitudes, lines=None) -> np.ndarray:
    """Schroeder's phases phi_k = -2 pi sum_{l<k} (k - l) A_l^2 / sum A^2 (for flat amplitudes: -pi k(k-1)/F)."""
    a2 = np.asarray(amplitudes, dtype=float) ** 2
    p = a2 / a2.sum()
    k = np.arange(a2.size)
    return -2.0 * np.pi * np.array([np.sum((kk - k[:kk]) * p[:kk]) for kk in k])


def random_phases(rng: np.random.Generator, n_u: int, n_lines: int):
    """Uniform random phases a (n_u, F) per input and b (n_u, F) per experiment."""
    return rng.uniform(0, 2 * np.pi, (n_u, n_lines)), rng.uniform(0, 2 * np.pi, (n_u, n_lines))


def experiment_phases(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """phi[e, i, k] = a[i, k] + b[e, k] + 2 pi i e / n_u: input i in experiment e (the orthogonal structure)."""
    n_u = a.shape[0]
    ie = np.outer(np.arange(n_u), np.arange(n_u))  # [e, i]
    return a[None, :, :] + b[:, None, :] + (2 * np.pi * ie / n_u)[:, :, None]


def realization_crest_factors(amp: np.ndarray, lines: np.ndarray, phases: np.ndarray, n: int, f0: float):
    """Crest factors (e, i, 2) of displacement and acceleration of a realization's signals on an n-sample period."""
    w = 2 * np.pi * f0 * lines
    d = multisine(amp, phases, lines, n)
    acc = multisine(amp * w ** 2, phases, lines, n)
    return np.stack([crest_factor(d), crest_factor(acc)], axis=-1)
