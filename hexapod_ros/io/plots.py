"""PNG plots of a multisine design (matplotlib, Agg, no pyplot: no global state, no display needed).

- :func:`plot_time_series`: one experiment, like the paper's figure 8: the whole experiment on top, zooms on the
  ramp-in and the ramp-out below, the ramps dashed, the junctions marked. Translations (mm) and rotations (deg) in
  separate blocks.
- :func:`plot_spectra`: like figure 9, the amplitude spectra of displacement and acceleration of one experiment's
  excitation (its P whole periods, ramps excluded, FFT over P N samples), one row per DOF, the designed lines marked.
  The acceleration spectrum is omega^2 times the displacement spectrum (the exact second derivative of the
  band-limited periodic signal).
- :func:`plot_crest_factor_table`: a table figure, one row per experiment, two columns (displacement, acceleration)
  per DOF.

:func:`write_plots` writes all of them next to a design file.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import LogLocator

from hexapod_ros.contract import DOFS
from hexapod_ros.core.multisine import (SEGMENT_EXCITATION, SEGMENT_RAMP_IN, SEGMENT_RAMP_OUT, Design,
                                        experiment_signal)

__all__ = ["plot_time_series", "plot_spectra", "plot_crest_factor_table", "write_plots"]

_TRANSLATIONS = ("x", "y", "z")
_UNITS = {"translation": ("mm", 1e3), "rotation": ("deg", 180.0 / math.pi)}
_COLOURS = {"x": "tab:red", "y": "tab:green", "z": "tab:blue", "roll": "tab:orange", "pitch": "tab:purple",
            "yaw": "tab:brown"}


def _new_figure(w: float, h: float) -> Figure:
    fig = Figure(figsize=(w, h), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _groups(dofs):
    out = []
    tr = [d for d in dofs if d in _TRANSLATIONS]
    ro = [d for d in dofs if d not in _TRANSLATIONS]
    if tr:
        out.append(("translation", tr))
    if ro:
        out.append(("rotation", ro))
    return out


def _draw_segments(ax, t, y, seg, colour, label):
    """Excitation solid, ramps dashed (each ramp drawn with one sample of overlap so the line is unbroken)."""
    exc = np.flatnonzero(seg == SEGMENT_EXCITATION)
    ax.plot(t[exc], y[exc], color=colour, lw=0.8, label=label)
    for code in (SEGMENT_RAMP_IN, SEGMENT_RAMP_OUT):
        idx = np.flatnonzero(seg == code)
        if idx.size == 0:
            continue
        if code == SEGMENT_RAMP_IN and idx[-1] + 1 < t.size:
            idx = np.append(idx, idx[-1] + 1)
        if code == SEGMENT_RAMP_OUT and idx[0] > 0:
            idx = np.insert(idx, 0, idx[0] - 1)
        ax.plot(t[idx], y[idx], color=colour, lw=1.2, ls="--")


def plot_time_series(design: Design, experiment: int, path) -> Path:
    """Figure 8 of the paper for one experiment: see the module docstring."""
    t, poses, seg = experiment_signal(design, experiment)
    s = design.spec
    r, e = design.locate(experiment)
    nr = s.ramp_samples
    t_start_exc = nr / s.sample_rate
    t_end_exc = (nr + s.periods * s.period_samples) / s.sample_rate
    zoom = max(2.0 * s.ramp_s, min(3.0, s.period_samples / s.sample_rate), 5.0 / s.sample_rate)
    groups = _groups(s.dofs)
    fig = _new_figure(12.0, 4.6 * len(groups) + 0.4)
    gs = fig.add_gridspec(2 * len(groups), 2, height_ratios=[1.15, 1.0] * len(groups))
    for g, (kind, dofs) in enumerate(groups):
        unit, k = _UNITS[kind]
        top = fig.add_subplot(gs[2 * g, :])
        zin = fig.add_subplot(gs[2 * g + 1, 0])
        zout = fig.add_subplot(gs[2 * g + 1, 1])
        for d in dofs:
            y = poses[:, DOFS.index(d)] * k
            for ax in (top, zin, zout):
                _draw_segments(ax, t, y, seg, _COLOURS[d], d)
        for p in range(1, s.periods):
            top.axvline(t_start_exc + p * s.period_samples / s.sample_rate, color="0.85", lw=0.6, zorder=0)
        for ax in (top, zin, zout):
            if nr:
                ax.axvline(t_start_exc, color="k", ls=":", lw=0.8)
                ax.axvline(t_end_exc, color="k", ls=":", lw=0.8)
            ax.set_ylabel(f"{kind} [{unit}]")
            ax.set_xlabel("time from the first ramp-in sample [s]")
            ax.grid(True, alpha=0.3)
        zin.set_xlim(0.0, min(t[-1], zoom))
        zout.set_xlim(max(0.0, t[-1] - zoom), t[-1])
        top.set_xlim(t[0], t[-1])
        top.set_title(f"{kind}s: the whole experiment", fontsize=9)
        zin.set_title("ramp-in (dashed) into period 0", fontsize=9)
        zout.set_title("last period into the ramp-out (dashed)", fontsize=9)
        top.legend(loc="upper right", fontsize=8, ncol=len(dofs))
    fig.suptitle(f"experiment {experiment} (realization {r}, experiment {e} of it): {s.periods} periods of "
                 f"{s.period_samples / s.sample_rate:g} s, band {s.f_min:g}-{s.f_max:g} Hz at {s.resolution:g} Hz; "
                 f"dashed: the ramps ({s.ramp_s:g} s each), dropped by the identification", fontsize=10)
    fig.savefig(path)
    return Path(path)


def plot_spectra(design: Design, experiment: int, path) -> Path:
    """Figure 9 of the paper (designed input only) for one experiment: see the module docstring."""
    t, poses, seg = experiment_signal(design, experiment, with_ramps=False)
    s = design.spec
    n = poses.shape[0]
    f = np.fft.rfftfreq(n, 1.0 / s.sample_rate)
    w2 = (2 * np.pi * f) ** 2
    f_hi = min(s.sample_rate / 2, max(1.5 * s.f_max, s.f_max + 5 * s.resolution))
    band = f <= f_hi
    lines_f = design.lines * s.f0
    w_lines = 2 * np.pi * lines_f
    nd = len(s.dofs)
    fig = _new_figure(12.0, 2.3 * nd + 0.8)
    axes = fig.subplots(nd, 2, squeeze=False)
    for j, d in enumerate(s.dofs):
        kind = "translation" if d in _TRANSLATIONS else "rotation"
        unit, k = _UNITS[kind]
        X = np.abs(np.fft.rfft(poses[:, DOFS.index(d)])) * 2.0 / n
        for col, (spec_, name, u, designed) in enumerate((
                (X * k, "displacement", unit, design.amplitudes[j] * k),
                (X * w2 * k, "acceleration", f"{unit}/s^2", design.amplitudes[j] * w_lines ** 2 * k))):
            ax = axes[j, col]
            top = designed.max()
            ax.semilogy(f[band], np.maximum(spec_[band], top * 1e-7), color=_COLOURS[d], lw=0.7,
                        label=f"FFT of {s.periods} periods")
            ax.semilogy(lines_f, designed, "o", mfc="none", mec="k", ms=4, label="designed lines")
            ax.axvspan(s.f_min, s.f_max, color="0.9", zorder=0)
            ax.set_ylim(top * 1e-6, top * 3)
            ax.yaxis.set_major_locator(LogLocator(base=10.0, numticks=4))
            ax.minorticks_off()
            ax.set_xlim(0, f_hi)
            ax.set_ylabel(f"{d} {name}\n[{u}]", fontsize=9)
            ax.grid(True, which="major", alpha=0.3)
            if j == nd - 1:
                ax.set_xlabel("frequency [Hz]")
            if j == 0:
                ax.set_title(f"{name} amplitude spectrum, experiment {experiment}", fontsize=10)
                ax.legend(loc="lower right", fontsize=8)
    fig.savefig(path)
    return Path(path)


def plot_crest_factor_table(design: Design, path, checks=None) -> Path:
    """The crest factors of every experiment and DOF (displacement / acceleration) as a table figure; with a
    ``DesignCheck``, a last column says whether the experiment passed the safety check and its largest scale."""
    s = design.spec
    col_labels = []
    for d in s.dofs:
        col_labels += [f"{d} disp", f"{d} acc"]
    if checks is not None:
        col_labels.append("check (scale)")
    cells, colours = [], []
    for i in range(design.n_experiments):
        r, e = design.locate(i)
        row, cc = [], []
        for j in range(design.n_u):
            for q in range(2):
                v = float(design.crest[r, e, j, q])
                row.append(f"{v:.3f}")
                cc.append("#fde0dd" if v > 2.0 else ("#e5f5e0" if v <= 1.5 else "white"))
        if checks is not None:
            x = checks.experiments[i]
            row.append(f"{'pass' if x.passed else 'FAIL'} ({x.scale:.3g}{'+' if x.capped else ''})")
            cc.append("#e5f5e0" if x.passed else "#fde0dd")
        cells.append(row)
        colours.append(cc)
    worst = []
    for j in range(design.n_u):
        for q in range(2):
            worst.append(f"{float(design.crest[:, :, j, q].max()):.3f}")
    if checks is not None:
        worst.append(f"{'pass' if checks.passed else 'FAIL'} ({checks.largest_scale:.3g})")
    cells.append(worst)
    colours.append(["#eeeeee"] * len(worst))
    row_labels = [f"exp {i} (r{design.locate(i)[0]})" for i in range(design.n_experiments)] + ["worst"]
    ncol = len(col_labels)
    fig = _new_figure(max(7.0, 1.2 + 0.85 * ncol + (0.6 if checks is not None else 0)),
                      1.2 + 0.3 * (len(cells) + 1))
    ax = fig.add_subplot(111)
    ax.axis("off")
    tab = ax.table(cellText=cells, rowLabels=row_labels, colLabels=col_labels, cellColours=colours, loc="center",
                   cellLoc="center")
    tab.auto_set_font_size(False)
    tab.set_fontsize(9)
    tab.scale(1.0, 1.25)
    ax.set_title(f"crest factors (max |u| / rms u over one period), {'optimised' if design.optimised else 'random'}"
                 f" phases\ngreen <= 1.5, red > 2 (a single sine: 1.414)"
                 + ("; check: largest passing amplitude scale" if checks is not None else ""), fontsize=9)
    fig.savefig(path)
    return Path(path)


def write_plots(design: Design, out_dir, checks=None) -> list:
    """All the plots of a design into ``out_dir``: ``timeseries_r<R>.png`` (the first experiment of each
    realization), ``spectra_e<NN>.png`` (the same experiments), ``crest_factors.png``. Returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for r in range(design.spec.realizations):
        i = r * design.n_u
        paths.append(plot_time_series(design, i, out / f"timeseries_r{r}.png"))
        paths.append(plot_spectra(design, i, out / f"spectra_e{i:02d}.png"))
    paths.append(plot_crest_factor_table(design, out / "crest_factors.png", checks))
    return paths
