"""PNG plots of a diagnosis (matplotlib Agg, no pyplot).

- :func:`plot_residual_spectra`: per load-cell channel, the spectrum of measured minus simulated (the mean period,
  every experiment's power summed) for the baseline and the extended model, with the noise floor and the excited
  lines marked.
- :func:`plot_line_ratios`: per channel, the magnitude and phase of measured over simulated at the excited lines,
  baseline and extended (a delay is a phase falling linearly with frequency, a lag also a falling magnitude, a
  gain a flat magnitude away from 1).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from hexapod_ros.core.effects import CHANNELS, line_ratio, simulate_data

__all__ = ["plot_residual_spectra", "plot_line_ratios"]
_UNITS = ("N", "N", "N", "N m", "N m", "N m")


def _figure(w, h) -> Figure:
    fig = Figure(figsize=(w, h), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _residual_power(model, data):
    """{period_s: (f (K,), power (K, 6), noise (6,), excited bins)} summed over experiments of each period."""
    out = {}
    for d in data:
        s = simulate_data(model, d)
        R = np.fft.rfft(d.mean - s, axis=0) / d.t.size
        K = d.t_fit.size // 2
        p = np.abs(R[1:K]) ** 2
        noise = d.var_fit / d.t_fit.size
        key = round(d.command.period_s, 9)
        if key in out:
            f, P, n, b = out[key]
            out[key] = (f, P + p, n + noise, b | set(d.command.bins.tolist()))
        else:
            out[key] = (np.arange(1, K) / d.command.period_s, p, noise, set(d.command.bins.tolist()))
    return out


def plot_residual_spectra(path, base, extended, data, title: str = "") -> Path:
    before, after = _residual_power(base, data), _residual_power(extended, data)
    fig = _figure(13, 9)
    axes = np.asarray(fig.subplots(3, 2, sharex=True)).T.ravel()
    for c, ax in enumerate(axes):
        for key in before:
            f, pb, noise, bins = before[key]
            pa = after[key][1]
            ax.semilogy(f, np.sqrt(pb[:, c]), color="tab:red", lw=0.8, label="baseline simulation")
            ax.semilogy(f, np.sqrt(pa[:, c]), color="tab:blue", lw=0.8, label="extended model")
            ax.axhline(np.sqrt(noise[c]), color="0.4", ls="--", lw=0.8, label="noise of the mean")
            exc = np.array(sorted(bins)) / key
            ax.plot(exc, np.full(exc.size, np.sqrt(noise[c]) * 0.3), "|", color="k", ms=6,
                    label="excited lines")
        ax.set_title(f"{CHANNELS[c]} residual ({_UNITS[c]} per bin)")
        ax.grid(True, which="both", alpha=0.3)
        if c in (2, 5):
            ax.set_xlabel("frequency (Hz)")
    h, lab = axes[0].get_legend_handles_labels()
    uniq = dict(zip(lab, h))
    axes[0].legend(uniq.values(), uniq.keys(), fontsize=8, loc="upper right")
    fig.suptitle(f"Measured minus simulated wrench, mean period {title}".strip())
    path = Path(path)
    fig.savefig(path)
    return path


def _ratios(model, data):
    """(f, measured / simulated, simulated amplitude over noise) at every experiment's lines, stacked."""
    f, R, W = [], [], []
    for d in data:
        k, r, w = line_ratio(model, d)
        f.append(k / d.command.period_s)
        R.append(r)
        W.append(w)
    return np.concatenate(f), np.concatenate(R), np.concatenate(W)


def plot_line_ratios(path, base, extended, data, title: str = "") -> Path:
    fb, Rb, Wb = _ratios(base, data)
    fa, Ra, Wa = _ratios(extended, data)
    fig = _figure(14, 7)
    axes = np.asarray(fig.subplots(2, 6, sharex=True))
    for c in range(6):
        ok_b, ok_a = Wb[:, c] > 10, Wa[:, c] > 10
        am, ap = axes[0, c], axes[1, c]
        am.plot(fb[ok_b], np.abs(Rb[ok_b, c]), ".", color="tab:red", ms=4, label="baseline")
        am.plot(fa[ok_a], np.abs(Ra[ok_a, c]), ".", color="tab:blue", ms=4, label="extended")
        ap.plot(fb[ok_b], np.degrees(np.angle(Rb[ok_b, c])), ".", color="tab:red", ms=4)
        ap.plot(fa[ok_a], np.degrees(np.angle(Ra[ok_a, c])), ".", color="tab:blue", ms=4)
        am.axhline(1.0, color="0.5", lw=0.6)
        ap.axhline(0.0, color="0.5", lw=0.6)
        am.set_title(CHANNELS[c])
        ap.set_xlabel("Hz")
        for ax in (am, ap):
            ax.grid(True, alpha=0.3)
        if not ok_b.any():
            am.text(0.5, 0.5, "no line above noise", transform=am.transAxes, ha="center", fontsize=8)
    axes[0, 0].set_ylabel("|measured / simulated|")
    axes[1, 0].set_ylabel("phase (deg)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"Measured over simulated at the excited lines (lines 10 x above the noise) {title}".strip())
    path = Path(path)
    fig.savefig(path)
    return path
