"""Residual analysis of a model against the steady state (:mod:`hexapod_ros.core.effects`, step 4): per channel
and line the ratio and phase of measured to simulated, the phase slope against frequency, coherence, energy at
non-excited lines (nonlinear distortion), and the correlation of the residual with the datum's displacement,
velocity, acceleration and the axial load."""
from __future__ import annotations

import numpy as np

from hexapod_ros.contract import DOFS, WRENCH_CHANNELS as CHANNELS
from hexapod_ros.core.effects.steady_state import PeriodData, residual_rel, simulate_data
from hexapod_ros.core.twin import TwinModel, untared_rest_reading

__all__ = ["line_ratio", "phase_slope", "analyse", "axial_spread"]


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
    """Residual analysis of ``model`` against the data (module docstring), as JSON-ready numbers."""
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


def axial_spread(model: TwinModel, data: list) -> float:
    """Half the largest swing of the simulated axial load Fz over the experiments (N)."""
    spread = 0.0
    for d in data:
        s = simulate_data(model, d)
        spread = max(spread, float(s[:, 2].max() - s[:, 2].min()) / 2)
    return spread
