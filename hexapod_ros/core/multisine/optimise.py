"""Crest-factor optimisation of a realization's phases (paper, eq. 11): the l_2p norm of displacement and
acceleration over every signal (Guillaume et al. 1991), ``p`` raised step by step, analytical gradients and scipy's
L-BFGS-B, then a minimax polish by sequential linear programming on the active peaks. Only the free phases ``a`` and
``b`` move, so the orthogonality of the experiments stays exact."""
from __future__ import annotations

import math
import numbers

import numpy as np
from scipy.optimize import linprog, minimize

from hexapod_ros.core.multisine.signals import experiment_phases, random_phases, realization_crest_factors
from hexapod_ros.core.multisine.spec import MultisineError

__all__ = ["optimise_phases"]


def _odd_power(r: np.ndarray, p: int) -> np.ndarray:
    """r^(2p - 1) for an integer p >= 1; by repeated squaring when p is a power of two (numpy's float ** int is a
    slow pow call per element): r^(2p - 2) = (r^2)^(2^m - 1) = r^2 * r^4 * ... * r^(2^m) for p = 2^m."""
    if p >= 1 and (p & (p - 1)) == 0:
        q = r * r
        acc = np.ones_like(r)
        for _ in range(int(round(math.log2(p)))):
            acc *= q
            q *= q
        return acc * r
    return r ** (2 * p - 1)


def _objective_factory(weights: np.ndarray, lines: np.ndarray, n_u: int, n: int):
    """l_2p objective of eq. 11 over every signal of a realization, and its analytical gradient.

    ``weights`` (2, F): amplitudes of displacement and of acceleration (A_k and A_k omega_k^2). The signals are
    x_sek(t) for kind s in {displacement, acceleration}, experiment e, input i. Returns f(theta, p) giving
    (log J, d log J / d theta) with J = [mean over t and signals of (x / rms)^(2p)]^(1 / 2p).
    """
    rms = np.sqrt(0.5 * (weights ** 2).sum(axis=1))  # (2,)
    F = lines.size
    wn = weights / rms[:, None]  # unit-rms amplitudes

    def f(theta, p):
        a = theta[: n_u * F].reshape(n_u, F)
        b = theta[n_u * F:].reshape(n_u, F)
        phi = experiment_phases(a, b)  # (e, i, F)
        E = np.exp(1j * phi)
        X = np.zeros((2, n_u, n_u, n // 2 + 1), dtype=complex)
        X[..., lines] = 0.5 * n * wn[:, None, None, :] * E[None]
        x = np.fft.irfft(X, n=n, axis=-1)  # (2, e, i, n), unit rms
        m = np.abs(x).max()
        r = x / m
        r2p1 = _odd_power(r, p)  # r^(2p - 1)
        S = np.sum(r2p1 * r)
        count = x.size
        logJ = (math.log(S / count) + 2 * p * math.log(m)) / (2 * p)
        # d logJ / dx = (1 / 2p) (1 / S) dS/dx,  dS/dx = 2p r^(2p-1) / m  -> g = r^(2p-1) / (m S)
        g = r2p1 / (m * S)
        G = np.fft.rfft(g, axis=-1)[..., lines]  # (2, e, i, F): sum_t g e^{-j w t}
        # d x / d phi_k = -A_k sin(w_k t + phi_k)  ->  d/dphi_k = -A_k Im(e^{j phi_k} conj(G_k))
        dphi = -np.sum(wn[:, None, None, :] * np.imag(E[None] * np.conj(G)), axis=0)  # (e, i, F)
        grad = np.concatenate([dphi.sum(axis=0).ravel(), dphi.sum(axis=1).ravel()])
        return logJ, grad

    return f


def _tie_halves(n_u: int, lines: np.ndarray, symmetric: bool):
    """Maps between the free phases and (a, b) of :func:`experiment_phases`.

    With ``symmetric`` (n_u even) the second half of the inputs and of the experiments repeats the first half a
    half-period later: a[i + n_u/2] = a[i] + pi k and b[e + n_u/2] = b[e] + pi k. Then input i + n_u/2 in
    experiment e, and input i in experiment e + n_u/2, are the signal of input i in experiment e delayed by half a
    period (and sign-flipped for odd e or odd i): the same crest factors, for a quarter of the signals to optimise.
    Any a and b keep the orthogonality, so these do too.
    """
    F = lines.size
    if not (symmetric and n_u % 2 == 0):
        def expand(th):
            return th[: n_u * F].reshape(n_u, F), th[n_u * F:].reshape(n_u, F)

        def reduce(ga, gb):
            return np.concatenate([ga.ravel(), gb.ravel()])

        def pack(a, b):
            return np.concatenate([a.ravel(), b.ravel()])
        return expand, reduce, pack
    h = n_u // 2
    shift = np.pi * lines[None, :]

    def expand(th):
        ah, bh = th[: h * F].reshape(h, F), th[h * F:].reshape(h, F)
        return np.concatenate([ah, ah + shift]), np.concatenate([bh, bh + shift])

    def reduce(ga, gb):
        return np.concatenate([(ga[:h] + ga[h:]).ravel(), (gb[:h] + gb[h:]).ravel()])

    def pack(a, b):
        return np.concatenate([a[:h].ravel(), b[:h].ravel()])
    return expand, reduce, pack


def _unit_rms_weights(amp: np.ndarray, lines: np.ndarray) -> np.ndarray:
    """(2, F) amplitudes of displacement and of acceleration (A_k and A_k k^2), each scaled to unit rms."""
    omega = lines.astype(float)  # omega in units of 2 pi f0: the scale cancels in a crest factor
    weights = np.stack([amp, amp * omega ** 2])
    return weights / np.sqrt(0.5 * (weights ** 2).sum(axis=1))[:, None]


def _signal_peaks(phi: np.ndarray, wn: np.ndarray, lines: np.ndarray, n: int, margin: float):
    """The local maxima of |x| of every signal within ``margin`` of the largest, refined in continuous time.

    ``phi`` (e, i, F) phases, ``wn`` (2, F) unit-rms amplitudes of the two kinds. The signals x_sei(tau) =
    sum_k wn_sk cos(k tau + phi_eik) are sampled on ``n`` points a period, each local maximum of |x| is refined by
    Newton steps on x' (each at most one sample long; kept only where it raises |x|). Returns ``(v, g, e, i)``:
    the peak values (crest factors, the rms being 1), ``g`` (P, F) d v / d phi_ei (envelope theorem: the peak's
    time does not move to first order) and the experiment and input of each peak.
    """
    X = np.zeros((2,) + phi.shape[:-1] + (n // 2 + 1,), dtype=complex)
    X[..., lines] = 0.5 * n * wn[:, None, None, :] * np.exp(1j * phi)[None]
    x = np.fft.irfft(X, n=n, axis=-1)
    ax = np.abs(x)
    cand = (ax >= np.roll(ax, 1, axis=-1)) & (ax > np.roll(ax, -1, axis=-1)) & (ax > ax.max() - margin)
    s, e, i, t = np.nonzero(cand)
    k = lines.astype(float)
    w, ph, sg = wn[s], phi[e, i], np.sign(x[s, e, i, t])
    tau0 = 2 * np.pi * t / n
    tau, h = tau0.copy(), 2 * np.pi / n
    for _ in range(3):
        arg = tau[:, None] * k + ph
        d1 = -(w * k * np.sin(arg)).sum(axis=1)
        d2 = -(w * k * k * np.cos(arg)).sum(axis=1)
        ok = sg * d2 < 0  # a maximum of |x|
        tau = tau + np.clip(np.where(ok, -d1 / np.where(ok, d2, 1.0), 0.0), -h, h)
    v = sg * (w * np.cos(tau[:, None] * k + ph)).sum(axis=1)
    worse = v < sg * x[s, e, i, t]
    tau[worse] = tau0[worse]
    arg = tau[:, None] * k + ph
    return sg * (w * np.cos(arg)).sum(axis=1), -sg[:, None] * w * np.sin(arg), e, i


def _minimax_polish(theta: np.ndarray, expand, reduce, n_u: int, m: int, wn: np.ndarray, lines: np.ndarray,
                    n: int, *, iterations: int = 30, delta: float = 0.05, margin: float = 0.05,
                    tol: float = 1e-6):
    """Lower the worst peak of the signals e < m, i < m by sequential linear programming on the free phases.

    Each iteration linearises every peak within ``margin`` of the worst (see :func:`_signal_peaks`) in the free
    phases ``theta`` (through ``reduce``, the transpose of the linear part of ``expand``: the steps move only the
    free phases, so the tied structure of :func:`_tie_halves` and the orthogonality stay exact) and solves min t subject to v_j + g_j . d <= t,
    |d| <= delta (HiGHS). A step is kept only if the refined worst peak drops; delta grows after a step that
    delivers most of the predicted drop and halves after one that does not. Stops after ``iterations`` linear
    programs, when delta falls below ``tol`` or when the predicted drop is negligible (a minimax stationary point).
    Returns ``(theta, worst before, worst after, iterations, accepted steps)``.
    """
    F, nf = lines.size, theta.size
    eye = np.eye(2 * n_u * F)
    R = np.stack([reduce(r[: n_u * F].reshape(n_u, F), r[n_u * F:].reshape(n_u, F)) for r in eye])  # (full, free)
    Ra, Rb = R[: n_u * F].reshape(n_u, F, nf), R[n_u * F:].reshape(n_u, F, nf)

    def peaks(th):
        a, b = expand(th)
        v, g, e, i = _signal_peaks(experiment_phases(a, b)[:m, :m], wn, lines, n, margin)
        return v, np.einsum("pf,pfn->pn", g, Ra[i] + Rb[e])

    v, J = peaks(theta)
    start = cur = float(v.max())
    c = np.zeros(nf + 1)
    c[-1] = 1.0
    done = accepted = 0
    while done < iterations and delta >= tol:
        done += 1
        res = linprog(c, A_ub=np.hstack([J, -np.ones((J.shape[0], 1))]), b_ub=-v,
                      bounds=[(-delta, delta)] * nf + [(None, None)], method="highs")
        if res.status != 0:
            delta *= 0.5
            continue
        d, predicted = res.x[:nf], float(res.x[-1])
        if cur - predicted <= 1e-10 * cur:
            break
        v_new, J_new = peaks(theta + d)
        new = float(v_new.max())
        if new < cur:
            rho = (cur - new) / (cur - predicted)
            theta, cur, v, J = theta + d, new, v_new, J_new
            accepted += 1
            delta = min(1.5 * delta, 0.5) if rho > 0.75 else (0.5 * delta if rho < 0.25 else delta)
        else:
            delta *= 0.5
    return theta, start, cur, done, accepted


def optimise_phases(amp: np.ndarray, lines: np.ndarray, n_u: int, a0: np.ndarray, b0: np.ndarray, *,
                    n_opt: int | None = None, p_schedule=(2, 4, 8, 16, 32, 64, 128, 256), maxiter: int = 300,
                    starts: int = 1, rng: np.random.Generator | None = None, symmetric: bool = True,
                    polish: bool = True, polish_iterations: int = 30, progress=None):
    """Crest-factor optimisation of a realization's phases (eq. 11, p raised step by step).

    ``amp`` (F,) displacement amplitudes, ``lines`` (F,) harmonic indices, ``a0``/``b0`` (n_u, F) starting phases.
    The signals are evaluated on ``n_opt`` samples a period (default: about 22 per period of the highest line, a
    power of two; the crest factors reported by :func:`realization_crest_factors` use the full period).
    ``symmetric`` (for an even n_u) ties the second half of the inputs and experiments to the first (see
    :func:`_tie_halves`): fewer signals to balance, lower crest factors and about four times faster. ``starts`` > 1
    runs that many whole optimisations (the given start, then random ones from ``rng``) and keeps the best: the
    landscape has many local minima. ``polish`` (default on) follows each run's l_2p schedule with a minimax polish
    of at most ``polish_iterations`` linear programs (:func:`_minimax_polish`): it lowers the worst peak itself,
    in the same free phases (the orthogonality stays exact), and keeps the l_2p result unless the worst peak,
    refined in continuous time, drops. Returns ``(a, b, info)``; ``info["history"]`` holds the worst crest factor
    (on the ``n_opt`` grid) after each step of p of the kept run, then ``("minimax", worst)`` after the polish;
    ``info["minimax"]`` the polish's worst before and after (continuous time), iterations and accepted steps.
    ``progress(p, worst)`` is called after each step of p and after the polish (p = ``"minimax"``).
    """
    F = lines.size
    if n_opt is None:
        n_opt = int(2 ** math.ceil(math.log2(max(256, 22 * int(lines.max())))))
    if starts > 1 and rng is None:
        raise MultisineError("optimise_phases: starts > 1 needs an rng for the extra starting points")
    if isinstance(polish_iterations, bool) or not isinstance(polish_iterations, numbers.Integral) \
            or polish_iterations < 1:
        raise MultisineError(f"optimise_phases: polish_iterations: expected a whole number >= 1, "
                             f"got {polish_iterations!r}")
    omega = lines.astype(float)  # omega in units of 2 pi f0: the scale cancels in a crest factor
    weights = np.stack([amp, amp * omega ** 2])
    f_full = _objective_factory(weights, lines, n_u, n_opt)
    expand, reduce, pack = _tie_halves(n_u, lines, symmetric)
    # the signals to polish: with the halves tied the others are delayed copies of those e, i < n_u / 2
    m = n_u // 2 if (symmetric and n_u % 2 == 0) else n_u
    wn = _unit_rms_weights(amp, lines)

    def f(th, p):
        a, b = expand(th)
        v, g = f_full(np.concatenate([a.ravel(), b.ravel()]), p)
        return v, reduce(g[: n_u * F].reshape(n_u, F), g[n_u * F:].reshape(n_u, F))

    def worst(th):
        a, b = expand(th)
        return float(realization_crest_factors(amp, lines, experiment_phases(a, b), n_opt, 1.0).max())

    best = None
    for s in range(starts):
        a_s, b_s = (a0, b0) if s == 0 else random_phases(rng, n_u, F)
        theta = pack(a_s, b_s)
        kept, kept_cf, history = theta.copy(), worst(theta), []
        for p in p_schedule:
            res = minimize(f, theta, args=(p,), jac=True, method="L-BFGS-B",
                           options=dict(maxiter=maxiter, gtol=1e-12, ftol=1e-15))
            theta = res.x
            cf = worst(theta)
            history.append((p, cf))
            if cf < kept_cf:
                kept, kept_cf = theta.copy(), cf
            if progress is not None:
                progress(p, cf)
        minimax = None
        if polish:
            polished, before, after, its, accepted = _minimax_polish(kept, expand, reduce, n_u, m, wn, lines, n_opt,
                                                                     iterations=polish_iterations)
            minimax = {"before": before, "after": after, "iterations": its, "accepted": accepted}
            if after < before:
                kept = polished
            kept_cf = worst(kept)
            history.append(("minimax", kept_cf))
            if progress is not None:
                progress("minimax", kept_cf)
        if best is None or kept_cf < best[1]:
            best = (kept, kept_cf, history, minimax)
    theta, cf, history, minimax = best
    a, b = expand(theta)
    return (np.mod(a, 2 * np.pi), np.mod(b, 2 * np.pi),
            {"history": history, "n_opt": n_opt, "worst_crest_factor": cf, "starts": starts, "symmetric": symmetric,
             "minimax": minimax})
