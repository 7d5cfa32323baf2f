"""Diagnosis: what the simulation gets wrong, why, and how much a better model gains (Part E). ROS-free.

The paper's identification under-predicted the added mass and over-predicted the damping; a debugging campaign
found a 41.1 ms trigger-to-motion delay, a residual phase lag and a gauge whose x and y sensitivity fell with the
axial load (paper, "Debugging Measures"). This module does that search on the data:

1. **Steady state.** A multisine experiment is exactly periodic after its ramp-in, so the measured wrench is
   averaged over its periods (:class:`PeriodData`) and compared with the twin's steady state for the recorded
   command (:func:`hexapod_ros.core.twin.simulate_period`). The scatter of the periods about their mean is the
   noise (as in the robust LPM, which estimates it the same way); it also splits the contract's residual exactly:
   ``||measured - simulated||^2 = P ||mean - simulated||^2 + sum_p ||period_p - mean||^2``.
2. **Candidate effects** (:data:`CATALOGUE`), each a model extension with parameters that the twin already knows
   (:class:`hexapod_ros.core.twin.TwinModel`): the contract's ``time_delay``, ``servo_lag``, ``loadcell_gain``,
   ``loadcell_load_coupling`` and ``datum_offset``, and ``quadratic_drag`` and ``loadcell_misalignment``. Each is
   fitted by least squares on the band-limited mean periods (every excited line and its harmonics; the DC bin is
   left out, so tare offsets and drift do not bias the fit), weighted by the noise variance.
3. **Selection**, greedy and forward: every remaining candidate is fitted on top of the accepted ones; the one
   with the lowest Bayesian information criterion ``chi^2 + q ln n`` (q parameters, n residuals) is accepted if
   its drop of chi^2 passes ``q ln n`` and removes at least ``min_gain`` of the misfit beyond the noise
   (``chi^2 - n``) and the contract's residual by at least ``min_residual_gain`` (0.1 %: on nearly noise-free
   data a physically immaterial effect can be significant); then all accepted parameters are refitted jointly. Look-alikes: a delay and a first-order lag
   both bend the phase, but the lag also lowers the magnitude, so their chi^2 differ; a load-dependent
   sensitivity is named over a constant gain only when its load-dependent part is significant by itself
   (``2 ln n`` better than gains on fx and fy), i.e. when the axial load varied enough to tell them apart.
   Exact ties go to the earlier name in :data:`PREFERENCE`.
4. **Residual analysis** (:func:`analyse`): per channel and line the ratio and phase of measured to simulated,
   the phase slope against frequency, coherence, energy at non-excited lines (nonlinear distortion), and the
   correlation of the residual with the datum's displacement, velocity, acceleration and the axial load.

Everything is numpy/scipy on arrays.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize

from hexapod_ros.core.twin import PeriodicCommand, TwinModel, simulate_period, untared_rest_reading

__all__ = ["simulate_data", "line_ratio", "PeriodData", "period_data", "Effect", "CATALOGUE", "PREFERENCE", "Finding", "Diagnosis", "diagnose",
           "residual_rel", "analyse", "effects_to_model", "model_effects_dict", "CHANNELS"]

CHANNELS = ("fx", "fy", "fz", "tx", "ty", "tz")
DOFS = ("x", "y", "z", "roll", "pitch", "yaw")


# ------------------------------------------------------------------------------------------------------ data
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


# --------------------------------------------------------------------------------------------------- effects
@dataclass(frozen=True)
class Effect:
    """A candidate model extension: its contract name, parameter names, and how it sets the twin.

    ``apply(model, theta)`` returns the model with the effect; ``theta`` has ``size`` numbers; ``scale`` is a
    typical magnitude (for the optimiser), ``lower``/``upper`` the bounds; ``null`` the value of a parameter the
    data cannot determine."""

    name: str
    labels: tuple
    null: tuple
    scale: tuple
    lower: tuple
    upper: tuple
    field_name: str
    what: str

    @property
    def size(self) -> int:
        return len(self.labels)

    def apply(self, model: TwinModel, theta) -> TwinModel:
        th = np.asarray(theta, dtype=float)
        if self.name == "time_delay":
            return model.with_effects(delay_s=max(0.0, float(th[0])))
        if self.name == "servo_lag":
            return model.with_effects(servo_time_constant_s=max(0.0, float(th[0])))
        if self.name == "loadcell_load_coupling":
            return model.with_effects(loadcell_coupling=(float(th[0]), float(th[1])))
        if self.name == "trigger_jitter":
            return model.with_effects(experiment_delays_s=tuple(
                (eid, max(-model.delay_s, float(v))) for eid, v in zip(self.labels, th)))
        return model.with_effects(**{self.field_name: th})

    def from_model(self, model: TwinModel) -> np.ndarray:
        if self.name == "time_delay":
            return np.array([model.delay_s])
        if self.name == "servo_lag":
            return np.array([model.servo_time_constant_s])
        if self.name == "loadcell_load_coupling":
            return np.array(model.loadcell_coupling, dtype=float)
        if self.name == "trigger_jitter":
            extra = dict(model.experiment_delays_s)
            return np.array([extra.get(eid, 0.0) for eid in self.labels])
        return np.asarray(getattr(model, self.field_name), dtype=float).copy()

    def parameters_json(self, theta, std, mask) -> tuple[dict, dict]:
        """(parameters, uncertainty) in the contract's form: None for what the data cannot determine."""
        th = [float(v) if m else None for v, m in zip(theta, mask)]
        sd = [float(v) if m and np.isfinite(v) else None for v, m in zip(std, mask)]
        if self.name == "time_delay":
            return {"delay_s": th[0]}, {"delay_s": sd[0]}
        if self.name == "servo_lag":
            return {"time_constant_s": th[0]}, {"time_constant_s": sd[0]}
        if self.name == "loadcell_gain":
            return {"gain": th}, {"gain": sd}
        if self.name == "loadcell_load_coupling":
            return {"coefficients": {"fx": th[0], "fy": th[1]}}, {"coefficients": {"fx": sd[0], "fy": sd[1]}}
        if self.name == "datum_offset":
            return {"offset_m": [v if v is not None else 0.0 for v in th]}, {"offset_m": sd}
        if self.name == "quadratic_drag":
            return {"coefficients": th}, {"coefficients": sd}
        if self.name == "loadcell_misalignment":
            return {"angles_rad": [v if v is not None else 0.0 for v in th]}, {"angles_rad": sd}
        if self.name == "trigger_jitter":
            return ({"extra_delay_s": {eid: (v if v is not None else 0.0) for eid, v in zip(self.labels, th)}},
                    {"extra_delay_s": dict(zip(self.labels, sd))})
        raise KeyError(self.name)

    def theta_from_json(self, params: dict) -> np.ndarray:
        """The inverse of :meth:`parameters_json` (a model file's entry); None becomes the null value."""
        def num(v, k):
            return self.null[k] if v is None else float(v)
        try:
            if self.name == "time_delay":
                raw = [params["delay_s"]]
            elif self.name == "servo_lag":
                raw = [params["time_constant_s"]]
            elif self.name == "loadcell_gain":
                raw = list(params["gain"])
            elif self.name == "loadcell_load_coupling":
                c = params["coefficients"]
                raw = [c.get("fx"), c.get("fy")]
            elif self.name == "datum_offset":
                raw = list(params["offset_m"])
            elif self.name == "quadratic_drag":
                raw = list(params["coefficients"])
            elif self.name == "trigger_jitter":
                raw = [params["extra_delay_s"][eid] for eid in self.labels]
            else:
                raw = list(params["angles_rad"])
        except (KeyError, TypeError, AttributeError) as exc:
            raise ValueError(f"effect {self.name}: parameters {params!r} lack {exc}") from None
        if len(raw) != self.size:
            raise ValueError(f"effect {self.name}: expected {self.size} parameter values, got {len(raw)}")
        th = np.array([num(v, k) for k, v in enumerate(raw)])
        if not np.isfinite(th).all():
            raise ValueError(f"effect {self.name}: parameters must be finite, got {raw}")
        lo, hi = np.array(self.lower), np.array(self.upper)
        if (th < lo).any() or (th > hi).any():
            raise ValueError(f"effect {self.name}: parameters {th.tolist()} outside [{self.lower}, {self.upper}]")
        return th


_INF = math.inf
CATALOGUE = {e.name: e for e in (
    Effect("time_delay", ("delay_s",), (0.0,), (0.01,), (0.0,), (1.0,), "delay_s",
           "the platform moves a fixed time after it is commanded"),
    Effect("servo_lag", ("time_constant_s",), (0.0,), (0.01,), (0.0,), (1.0,), "servo_time_constant_s",
           "the platform follows its command through a first-order lag"),
    Effect("loadcell_gain", CHANNELS, (1.0,) * 6, (0.01,) * 6, (0.2,) * 6, (5.0,) * 6, "loadcell_gain",
           "a channel of the load cell reads a constant fraction of the true value"),
    Effect("loadcell_load_coupling", ("fx", "fy"), (0.0, 0.0), (1e-4, 1e-4), (-0.01, -0.01), (0.01, 0.01),
           "loadcell_coupling", "fx and fy sensitivity change with the axial load: measured = true (1 + k Fz)"),
    Effect("datum_offset", ("x", "y", "z"), (0.0,) * 3, (0.01,) * 3, (-1.0,) * 3, (1.0,) * 3, "datum_offset_m",
           "the payload's true centre of gravity is offset from the configured one (platform axes)"),
    Effect("quadratic_drag", ("x", "y", "z"), (0.0,) * 3, (10.0,) * 3, (0.0,) * 3, (1e5,) * 3, "quadratic_drag",
           "a viscous form drag f = -c |v| v on the translational DOFs of the datum"),
    Effect("loadcell_misalignment", ("roll", "pitch", "yaw"), (0.0,) * 3, (0.01,) * 3, (-0.3,) * 3, (0.3,) * 3,
           "loadcell_misalignment_rad", "the load cell's axes are turned by small angles from the configured ones"),
    Effect("trigger_jitter", (), (), (), (), (), "experiment_delays_s",
           "each experiment's motion starts its own extra time after the common delay (a trigger raised late)"),
)}


def jitter_effect(experiment_ids) -> Effect:
    """``trigger_jitter`` for these experiments: one extra delay each, relative to ``time_delay`` (s)."""
    n = len(experiment_ids)
    return Effect("trigger_jitter", tuple(str(e) for e in experiment_ids), (0.0,) * n, (0.005,) * n, (-0.5,) * n,
                  (0.5,) * n, "experiment_delays_s", CATALOGUE["trigger_jitter"].what)


# ties (fits within the information criterion of each other) go to the earlier, simpler explanation
PREFERENCE = ("time_delay", "loadcell_gain", "datum_offset", "servo_lag", "loadcell_load_coupling",
              "quadratic_drag", "loadcell_misalignment", "trigger_jitter")


# ------------------------------------------------------------------------------------------------ evaluation
def simulate_data(model: TwinModel, d: "PeriodData", t=None) -> np.ndarray:
    """The model's steady state for experiment ``d`` (with its own extra delay, if the model has one) at times
    ``t`` (default: its wrench samples)."""
    return simulate_period(model.for_experiment(d.experiment_id), d.command, d.t if t is None else t)


def _sim_fit(model: TwinModel, d: PeriodData) -> np.ndarray:
    s = simulate_data(model, d, d.t_fit)
    return s - s.mean(axis=0)[None, :]


def chi2_terms(model: TwinModel, data: list) -> np.ndarray:
    """Noise-weighted residuals of the band-limited mean periods, one array (all experiments)."""
    out = [((d.mean_fit - _sim_fit(model, d)) / np.sqrt(d.var_fit)[None, :]).ravel() for d in data]
    return np.concatenate(out)


def chi2(model: TwinModel, data: list) -> float:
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


# --------------------------------------------------------------------------------------------------- fitting
@dataclass
class _Term:
    effect: Effect
    theta: np.ndarray
    mask: np.ndarray  # which parameters are free (determinable)
    std: np.ndarray = field(default_factory=lambda: np.zeros(0))


def _model_of(base: TwinModel, terms: list) -> TwinModel:
    m = base
    for t in terms:
        m = t.effect.apply(m, t.theta)
    return m


def _determinable(effect: Effect, base: TwinModel, data: list, terms: list) -> np.ndarray:
    """Which of the effect's parameters the data can determine (the others stay at their null value)."""
    mask = np.ones(effect.size, dtype=bool)
    if effect.name in ("loadcell_gain", "loadcell_load_coupling"):
        # a channel whose simulated signal is buried in noise: its gain cannot be read
        m = _model_of(base, terms)
        snr = np.zeros(6)
        for d in data:
            s = _sim_fit(m, d)
            snr += (s ** 2).sum(axis=0) / d.var_fit
        ok = snr > 1e4  # the gain to about 1 % (1 / sqrt(snr))
        mask = ok.copy() if effect.name == "loadcell_gain" else ok[:2].copy()
        names = [t.effect.name for t in terms]
        if effect.name == "loadcell_gain" and "loadcell_load_coupling" in names:
            mask[[0, 1]] = False
    elif effect.name == "quadratic_drag":
        moving = set()
        for d in data:
            moving |= set(d.dofs)
        mask = np.array([x in moving for x in DOFS[:3]])
    elif effect.name == "trigger_jitter":
        mask[0] = False  # the first experiment's delay is the common one
    return mask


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
        out.append(_Term(t.effect, th, t.mask.copy(), t.std))
    return out


def _fit(base: TwinModel, data: list, fixed: list, free: list, max_nfev: int = 60) -> tuple[list, float, np.ndarray]:
    """Least squares of the ``free`` terms' parameters with ``fixed`` held; returns (terms, chi2, std)."""
    x0, lo, hi, sc = _pack(free)
    if x0.size == 0:
        return free, chi2(_model_of(base, fixed + free), data), np.zeros(0)
    x0 = np.clip(x0, lo + 0.05 * sc, hi - 0.05 * sc)  # off the bounds: the trust region would crawl along them

    def res(x):
        return chi2_terms(_model_of(base, fixed + _unpack(free, x)), data)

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


def _start(effect: Effect, base: TwinModel, data: list, fixed: list) -> np.ndarray:
    """A start for the effect's parameters: its null value, or for a delay / lag the best of a coarse grid (their
    chi^2 has more than one valley when the phase turns by more than a radian over the band)."""
    th = np.array(effect.null, dtype=float)
    current = effect.from_model(_model_of(base, fixed))
    if effect.name == "trigger_jitter":
        return np.zeros(effect.size)
    if effect.name in ("time_delay", "servo_lag"):
        grid = np.concatenate([[current[0]], [0.0, 0.002, 0.005, 0.01], np.arange(0.02, 0.3001, 0.02)])
        vals = [chi2(effect.apply(_model_of(base, fixed), [g]), data) for g in grid]
        th[0] = grid[int(np.argmin(vals))]
    elif effect.name == "loadcell_gain":
        th = current
    return th


def _screen(name: str, base: TwinModel, data: list, terms: list, only=None):
    """Fit effect ``name`` on top of the accepted ``terms``: (name, fitted terms, chi2, q) or None when the data
    cannot determine any of its parameters. ``only`` restricts to some parameters. A load coupling is fitted
    with the fx / fy gains set free of their static part (it belongs to the coupling)."""
    e = CATALOGUE[name]
    if name == "trigger_jitter":
        # relative to the common delay, which must be there first; the first experiment is the reference
        if len(data) < 2 or not any(t.effect.name == "time_delay" for t in terms):
            return None
        e = jitter_effect([d.experiment_id for d in data])
    mask = _determinable(e, base, data, terms)
    if only is not None:
        keep = np.zeros_like(mask)
        keep[list(only)] = True
        mask &= keep
    if not mask.any():
        return None
    cand = _Term(e, _start(e, base, data, terms), mask)
    fixed, free = list(terms), [cand]
    names = [t.effect.name for t in terms]
    if name == "loadcell_load_coupling" and "loadcell_gain" in names:
        g = terms[names.index("loadcell_gain")]
        g2 = _Term(g.effect, g.theta.copy(), g.mask.copy(), g.std)
        g2.theta[[0, 1]] = 1.0
        g2.mask[[0, 1]] = False
        fixed = [t for t in terms if t is not g]
        free = [g2, cand]
    fitted, c2, _ = _fit(base, data, fixed, free)
    return name, fitted, c2, int(mask.sum())


# ------------------------------------------------------------------------------------------------ selection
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
    """Greedy forward selection of effects (module docstring, step 3). ``candidates``: names from
    :data:`CATALOGUE` (default all); at most ``max_effects`` are accepted. ``progress(message)`` reports each
    fit."""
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
            trial = _screen(name, base, data, terms)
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
            gain_xy = _screen("loadcell_gain", base, data, terms, only=(0, 1))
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
        refit, c2_joint, _ = _fit(base, data, [], all_terms, max_nfev=80)
        if c2_joint > c2:  # the joint fit must not be worse than the screening fit
            refit, c2_joint = all_terms, chi2(_model_of(base, all_terms), data)
        model = _model_of(base, refit)
        rr_after = residual_rel(model, data)
        gain = 1.0 - rr_after / rr_now if rr_now > 0 else 0.0
        if gain < min_residual_gain:  # significant but immaterial (a 0.1 % gain on a noise-free fake)
            rejected.append((name, drop, threshold))
            break
        terms = refit
        findings.append((name, rr_now, rr_after, gain, c2_now - c2_joint, q))
        c2_now, rr_now = c2_joint, rr_after
    model = _model_of(base, terms)
    out = []
    for (name, before, after, gain, dchi, q) in findings:
        t = next(t for t in terms if t.effect.name == name)
        params, unc = t.effect.parameters_json(t.theta, t.std, t.mask)
        out.append(Finding(name, params, unc, before, after, gain, evidence(name, t, base, model, data), dchi, q))
    return Diagnosis(rr_base, rr_now, out, model, base, c2_base, c2_now, n_res, rejected, terms)


# --------------------------------------------------------------------------------------------------- analysis
def line_ratio(model: TwinModel, d: PeriodData):
    """(lines, ratio (L, 6) complex measured / simulated, weight (L, 6)) at the experiment's excited lines."""
    s = simulate_data(model, d)
    M = np.fft.rfft(d.mean, axis=0) / d.mean.shape[0]
    S = np.fft.rfft(s, axis=0) / s.shape[0]
    k = d.lines
    with np.errstate(divide="ignore", invalid="ignore"):
        R = M[k] / S[k]
    noise = np.sqrt(d.var_fit / d.t_fit.size)  # per-bin amplitude noise of the mean (white within the band)
    w = np.abs(S[k]) / noise[None, :]
    return k, R, w


def phase_slope(model: TwinModel, data: list):
    """Per channel: (slope of the measured/simulated phase against frequency, deg/Hz; the delay it means, s;
    mean ratio magnitude), weighted by the simulated amplitude over the noise; NaN where no line is informative."""
    f_all, ph_all, w_all, mag_all = [], [], [], []
    for d in data:
        k, R, w = line_ratio(model, d)
        f_all.append(np.repeat((k / d.command.period_s)[:, None], 6, axis=1))
        ph_all.append(np.angle(R))
        w_all.append(np.where(w > 10, w, 0.0))
        mag_all.append(np.abs(R))
    f, ph, w, mag = (np.concatenate(a) for a in (f_all, ph_all, w_all, mag_all))
    out = []
    for c in range(6):
        wc = np.nan_to_num(w[:, c])
        if wc.sum() <= 0 or (wc > 0).sum() < 2:
            out.append((float("nan"), float("nan"), float("nan")))
            continue
        ok = wc > 0
        slope = np.polyfit(f[ok, c], ph[ok, c], 1, w=wc[ok])[0]  # rad/Hz, line through any offset
        out.append((float(np.degrees(slope)), float(-slope / (2 * np.pi)),
                    float(np.average(mag[ok, c], weights=wc[ok]))))
    return out


def analyse(model: TwinModel, data: list) -> dict:
    """Residual analysis of ``model`` against the data (module docstring, step 4), as JSON-ready numbers."""
    per_exp = []
    corr_acc = np.zeros((6, 4))
    den = np.zeros(6)
    for d in data:
        s = simulate_data(model, d)
        r = d.mean - s
        M = np.fft.rfft(d.mean, axis=0) / d.t.size
        K = d.t_fit.size // 2
        bins = np.arange(1, K)
        excited = np.isin(bins, d.command.bins)
        noise_bin = d.var_fit / d.t_fit.size  # power per bin of the mean's noise
        p_other = (np.abs(M[bins[~excited]]) ** 2).sum(axis=0)
        p_exc = (np.abs(M[bins[excited]]) ** 2).sum(axis=0)
        distortion = (p_other - noise_bin * (~excited).sum()) / np.maximum(p_exc, 1e-300)
        spec = d.period_spectra[:, d.lines]  # (P, L, 6)
        coh = np.abs(spec.mean(axis=0)) ** 2 / np.maximum((np.abs(spec) ** 2).mean(axis=0), 1e-300)
        # regressors: datum displacement, velocity, acceleration of the excited DOFs, and the axial load
        c = d.command
        iw = 1j * c.omega[:, None]
        E = np.exp(1j * np.outer(d.t, c.omega))
        disp = 2 * (E @ c.X).real
        vel = 2 * (E @ (iw * c.X)).real
        acc = 2 * (E @ (iw * iw * c.X)).real
        fz = d.mean[:, 2] + untared_rest_reading(model)[2]
        cols = [DOFS.index(x) for x in d.dofs]
        regs = {"displacement": disp[:, cols], "velocity": vel[:, cols], "acceleration": acc[:, cols],
                "axial_load": fz[:, None]}
        corr = {}
        rc = r - r.mean(axis=0)
        for name, X in regs.items():
            Xc = X - X.mean(axis=0)
            num = np.abs(Xc.T @ rc)  # (n_reg, 6)
            dn = np.sqrt((Xc ** 2).sum(axis=0))[:, None] * np.sqrt((rc ** 2).sum(axis=0))[None, :]
            with np.errstate(divide="ignore", invalid="ignore"):
                cc = np.where(dn > 0, num / dn, 0.0)
            corr[name] = cc.max(axis=0)
        for j, name in enumerate(("displacement", "velocity", "acceleration", "axial_load")):
            corr_acc[:, j] += corr[name] * (rc ** 2).sum(axis=0)
        den += (rc ** 2).sum(axis=0)
        per_exp.append({"experiment_id": d.experiment_id,
                        "residual_rms": np.sqrt((r ** 2).mean(axis=0)).tolist(),
                        "coherence_min": np.nanmin(coh, axis=0).tolist(),
                        "distortion": distortion.tolist(),
                        "correlation": {k: v.tolist() for k, v in corr.items()}})
    slopes = phase_slope(model, data)
    with np.errstate(divide="ignore", invalid="ignore"):
        corr_mean = np.where(den[:, None] > 0, corr_acc / den[:, None], 0.0)
    return {"channels": list(CHANNELS),
            "residual_rel": residual_rel(model, data),
            "phase_slope_deg_per_hz": [s[0] for s in slopes],
            "delay_from_phase_s": [s[1] for s in slopes],
            "ratio_magnitude": [s[2] for s in slopes],
            "correlation": {name: corr_mean[:, j].tolist() for j, name in
                            enumerate(("displacement", "velocity", "acceleration", "axial_load"))},
            "experiments": per_exp}


def _fmt(v, unit="", digits=3):
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.{digits}g}{unit}"


def evidence(name: str, term: _Term, base: TwinModel, model: TwinModel, data: list) -> str:
    """One sentence a person can check in the data and the plots."""
    th, sd = term.theta, term.std
    slopes = phase_slope(base, data)
    informative = [c for c in range(6) if np.isfinite(slopes[c][0])]
    best = max(informative, key=lambda c: abs(slopes[c][0])) if informative else 0
    if name == "time_delay":
        return (f"the phase of measured to simulated falls linearly with frequency at {slopes[best][0]:.2f} deg/Hz on "
                f"{CHANNELS[best]} (a delay of {slopes[best][1] * 1e3:.1f} ms) while the magnitude ratio stays "
                f"{slopes[best][2]:.3f}; fitted delay {th[0] * 1e3:.2f} +- {sd[0] * 1e3:.2f} ms")
    if name == "servo_lag":
        T = th[0]
        fmax = max(float(d.command.omega.max()) for d in data) / (2 * np.pi)
        return (f"the phase lags as -atan(w T) and the magnitude ratio falls to {1 / math.hypot(1, 2 * math.pi * fmax * T):.3f} "
                f"at {fmax:.2f} Hz, as a first-order lag of T = {T * 1e3:.2f} +- {sd[0] * 1e3:.2f} ms does (a pure delay "
                "keeps the magnitude)")
    if name == "loadcell_gain":
        dev = [(c, th[c]) for c in range(6) if term.mask[c]]
        c, g = max(dev, key=lambda cg: abs(cg[1] - 1.0))
        others = [abs(th[k] - 1) for k in range(6) if term.mask[k] and k != c]
        ratio = slopes[c][2]
        unread = [CHANNELS[k] for k in range(6) if not term.mask[k]]
        return (f"{CHANNELS[c]} reads {g:.4f} +- {sd[c]:.4f} of the simulated value (measured/simulated "
                f"{ratio:.4f} at its lines, flat with frequency and with no phase slope)"
                + (f", the other channels within {100 * max(others):.2f} % of 1" if others else "")
                + (f"; {', '.join(unread)} carry too little signal to be read" if unread else "")
                + ("; the axial load did not vary enough to tell a load-dependent sensitivity from this gain"
                   if _axial_spread(base, data) < 0.05 * abs(untared_rest_reading(base)[2]) else ""))
    if name == "loadcell_load_coupling":
        fz0 = untared_rest_reading(base)[2]
        spread = _axial_spread(base, data)
        parts = []
        for k, ch in enumerate(("fx", "fy")):
            if term.mask[k]:
                parts.append(f"k_{ch} = {th[k]:.3g} +- {sd[k]:.2g} 1/N ({100 * th[k] * fz0:+.1f} % at the static "
                             f"{fz0:.1f} N)")
            else:
                parts.append(f"{ch} carries too little signal to be read")
        return (f"the {'/'.join(ch for k, ch in enumerate(('fx', 'fy')) if term.mask[k])} sensitivity follows the "
                f"axial load: {'; '.join(parts)}; Fz swung by +-{spread:.1f} N during the runs and a constant gain "
                "fits worse")
    if name == "datum_offset":
        return (f"the moments carry m a x r of a centre of gravity {np.round(th * 1e3, 1).tolist()} mm from the "
                f"configured one (+- {np.round(np.nan_to_num(sd) * 1e3, 2).tolist()} mm): the torque residual "
                "correlates with the acceleration")
    if name == "quadratic_drag":
        return (f"the force residual grows as |v| v (odd harmonics at the non-excited lines): drag coefficients "
                f"{np.round(th, 2).tolist()} N s^2/m^2 (+- {np.round(np.nan_to_num(sd), 2).tolist()})")
    if name == "loadcell_misalignment":
        return (f"forces leak between the load cell's axes as from a turn of {np.round(np.degrees(th), 3).tolist()} deg "
                f"(+- {np.round(np.degrees(np.nan_to_num(sd)), 3).tolist()} deg) of its axes")
    if name == "trigger_jitter":
        total = {eid: 1e3 * (model.delay_s + v) for eid, v in zip(term.effect.labels, th)}
        lo, hi = min(total, key=total.get), max(total, key=total.get)
        return (f"the phase slope differs between experiments: the motion lags its command by {total[lo]:.1f} ms in "
                f"{lo} and {total[hi]:.1f} ms in {hi} (per-experiment delays +- "
                f"{1e3 * float(np.nanmax(np.nan_to_num(sd, nan=0.0))):.2f} ms); one delay for all cannot fit both")
    return name


def _axial_spread(model: TwinModel, data: list) -> float:
    spread = 0.0
    for d in data:
        s = simulate_data(model, d)
        spread = max(spread, float(s[:, 2].max() - s[:, 2].min()) / 2)
    return spread


# ---------------------------------------------------------------------------------------------- model files
def model_effects_dict(model: TwinModel) -> dict:
    """The effects a model carries, in the contract's parameter form (only those away from their null)."""
    out = {}
    for name in PREFERENCE:
        e = CATALOGUE[name]
        if name == "trigger_jitter":
            if not model.experiment_delays_s:
                continue
            e = jitter_effect([k for k, _ in model.experiment_delays_s])
        th = e.from_model(model)
        if np.allclose(th, e.null):
            continue
        params, _ = e.parameters_json(th, np.zeros(e.size), np.ones(e.size, dtype=bool))
        out[name] = params
    return out


def effects_to_model(model: TwinModel, effects: dict) -> TwinModel:
    """Apply a model file's ``effects`` mapping ({name: parameters}) to ``model``; raises ValueError naming an
    unknown effect or a bad parameter."""
    if not isinstance(effects, dict):
        raise ValueError(f"effects: expected a mapping of effect name to parameters, got {type(effects).__name__}")
    for name, params in effects.items():
        if name not in CATALOGUE:
            raise ValueError(f"effects: unknown effect {name!r}; the catalogue has {sorted(CATALOGUE)}")
        if not isinstance(params, dict):
            raise ValueError(f"effects.{name}: expected a mapping of parameters, got {params!r}")
        e = CATALOGUE[name]
        if name == "trigger_jitter":
            extra = params.get("extra_delay_s")
            if not isinstance(extra, dict) or not extra:
                raise ValueError(f"effect trigger_jitter: expected extra_delay_s: {{experiment_id: s}}, got {params!r}")
            e = jitter_effect(list(extra))
        model = e.apply(model, e.theta_from_json(params))
    return model
