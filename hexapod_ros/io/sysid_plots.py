"""PNG plots of an identification (matplotlib Agg, no pyplot).

- :func:`plot_matrix_grid`: the 6 x 6 grid of total mass or damping against frequency, each element with its
  +-2 sigma band, the prediction as "+" markers and the solid mass dashed (the paper's figures 16 to 18).
- :func:`plot_frf`: the FRF of each excited DOF's diagonal (magnitude and phase of G = a / f, figure 10 a and c)
  and the total mass and damping on the diagonal (figure 10 b and d).
"""
from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from hexapod_ros.contract import DOFS

__all__ = ["plot_matrix_grid", "plot_frf", "write_identification_plots", "matrix_grid_figure", "frf_figure",
           "UNITS_MASS", "UNITS_DAMPING", "UNITS_FRF"]

#: units of element [i][j] (force channel i, motion of DOF j) of the total mass M' (force per acceleration) and of
#: the damping C (force per velocity), and of the diagonal of G = a / f (acceleration per force), SI with rad
UNITS_MASS = [["kg"] * 3 + ["kg m"] * 3] * 3 + [["kg m"] * 3 + ["kg m^2"] * 3] * 3
UNITS_DAMPING = [["N s/m"] * 3 + ["N s/rad"] * 3] * 3 + [["N s"] * 3 + ["N m s/rad"] * 3] * 3
UNITS_FRF = ["1/kg"] * 3 + ["1/(kg m^2)"] * 3


def _figure(w, h) -> Figure:
    fig = Figure(figsize=(w, h), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _suptitle(fig: Figure, text: str, fontsize: float = 10.0):
    """The figure's title, wrapped (and, for a very narrow figure, shrunk) until it fits the figure's width: a
    one-column grid (a SISO test) or a long bag name clipped it at both sides. Constrained layout keeps its height
    inside the figure."""
    renderer = fig.canvas.get_renderer()
    room = 0.96 * fig.bbox.width
    width = max(20, int(fig.get_figwidth() * 72 / (0.55 * fontsize)))   # characters a line, a first guess
    title = None
    while True:
        lines = [textwrap.fill(line, width) if line else line for line in text.split("\n")]
        if title is None:
            title = fig.suptitle("\n".join(lines), fontsize=fontsize)
        else:
            title.set_text("\n".join(lines))
            title.set_fontsize(fontsize)
        if title.get_window_extent(renderer).width <= room:
            return title
        if width > 20:
            width = max(20, int(width * 0.85))
        elif fontsize > 5:
            fontsize -= 1
        else:
            return title


def plot_matrix_grid(path, f_hz, values, std=None, prediction=None, solid=None, title="", units=UNITS_MASS,
                     columns=None):
    """6 x 6 panels of ``values`` (F, 6, 6) over ``f_hz``; ``std`` (F, 6, 6) draws a +-2 sigma band;
    ``prediction`` ``(f_p, (F_p, 6, 6))`` draws "+" markers; ``solid`` (6, 6) a dashed line; ``columns`` the
    excited DOF indices (one column of panels each). Written to ``path`` (see :func:`matrix_grid_figure`)."""
    matrix_grid_figure(f_hz, values, std, prediction, solid, title, units, columns).savefig(path)
    return Path(path)


def matrix_grid_figure(f_hz, values, std=None, prediction=None, solid=None, title="", units=UNITS_MASS,
                       columns=None) -> Figure:
    """The figure of :func:`plot_matrix_grid`; each panel's y axis labelled with the element's unit."""
    cols = list(range(6)) if columns is None else list(columns)
    fig = _figure(3.0 * len(cols) + 1.5, 14)
    axes = np.asarray(fig.subplots(6, len(cols), sharex=True, squeeze=False))
    for i in range(6):
        for c, j in enumerate(cols):
            ax = axes[i, c]
            v = values[:, i, j]
            ax.plot(f_hz, v, "-", color="tab:blue", lw=1.2)
            if std is not None:
                s = std[:, i, j]
                ax.fill_between(f_hz, v - 2 * s, v + 2 * s, color="tab:blue", alpha=0.25, lw=0)
            if prediction is not None:
                fp, vp = prediction
                ax.plot(fp, vp[:, i, j], "+", color="tab:red", ms=5)
            if solid is not None and (abs(solid[i, j]) > 0 or i == j):
                ax.axhline(solid[i, j], color="k", ls="--", lw=0.8)
            ax.set_title(f"[{DOFS[i]}, {DOFS[j]}]", fontsize=8)
            ax.set_ylabel(units[i][j], fontsize=7)
            ax.tick_params(labelsize=7)
            if i == 5:
                ax.set_xlabel("f (Hz)", fontsize=8)
    _suptitle(fig, title + "\n(line: estimate, band: +-2 sigma, +: prediction, dashed: solid mass; columns: the "
              "excited DOFs)")
    return fig


def plot_frf(path, f_hz, G, G_std, Mt, C, columns, solid=None, pred=None, title=""):
    """For each excited DOF j: |G_jj|, its phase (deg), the total mass M'_jj and the damping C_jj (figure 10),
    written to ``path`` (see :func:`frf_figure`)."""
    frf_figure(f_hz, G, G_std, Mt, C, columns, solid, pred, title).savefig(path)
    return Path(path)


def frf_figure(f_hz, G, G_std, Mt, C, columns, solid=None, pred=None, title="") -> Figure:
    """The figure of :func:`plot_frf`: every y axis with its unit (:data:`UNITS_FRF`, :data:`UNITS_MASS`,
    :data:`UNITS_DAMPING` on the diagonal)."""
    n = len(columns)
    fig = _figure(14, 3.0 * n + 0.5)
    axes = np.atleast_2d(fig.subplots(n, 4))
    for r, j in enumerate(columns):
        g = G[:, j, j]
        ax = axes[r]
        ax[0].semilogy(f_hz, np.abs(g), "-o", ms=3)
        ax[0].fill_between(f_hz, np.abs(g) - 2 * G_std[:, j, j], np.abs(g) + 2 * G_std[:, j, j], alpha=0.25)
        ax[0].set_ylabel(f"|G| {DOFS[j]} ({UNITS_FRF[j]})")
        ax[1].plot(f_hz, np.degrees(np.angle(g)), "-o", ms=3)
        ax[1].set_ylabel("phase (deg)")
        ax[2].plot(f_hz, Mt[:, j, j], "-o", ms=3, label="estimate")
        ax[3].plot(f_hz, C[:, j, j], "-o", ms=3, label="estimate")
        if solid is not None:
            ax[2].axhline(solid[j, j], color="k", ls="--", lw=0.8, label="solid mass")
        if pred is not None:
            fp, Mp, Cp = pred
            ax[2].plot(fp, Mp[:, j, j], "+", color="tab:red", label="prediction")
            ax[3].plot(fp, Cp[:, j, j], "+", color="tab:red", label="prediction")
        ax[2].set_ylabel(f"total mass {DOFS[j]} ({UNITS_MASS[j][j]})")
        ax[3].set_ylabel(f"damping {DOFS[j]} ({UNITS_DAMPING[j][j]})")
        ax[2].legend(fontsize=7)
        for a in ax:
            a.set_xlabel("f (Hz)")
            a.grid(alpha=0.3)
    _suptitle(fig, title)
    return fig


def write_identification_plots(out_dir, ident, prediction=None, title="") -> list:
    """``total_mass.png``, ``damping.png`` and ``frf.png`` in ``out_dir``; ``prediction`` ``(f, M', C)``."""
    out_dir = Path(out_dir)
    f = ident.frequencies_hz
    cols = [DOFS.index(d) for d in ident.excited_dofs]
    std = ident.H_std / np.sqrt(2)
    pm = None if prediction is None else (prediction[0], prediction[1])
    pc = None if prediction is None else (prediction[0], prediction[2])
    paths = [
        plot_matrix_grid(out_dir / "total_mass.png", f, ident.total_mass, std, pm, ident.solid_mass,
                         f"Total mass M' = Re(G^-1) (eq. 13) {title}", UNITS_MASS, cols),
        plot_matrix_grid(out_dir / "damping.png", f, ident.damping, std * (2 * np.pi * f)[:, None, None], pc, None,
                         f"Damping C = -w Im(G^-1) (eq. 14) {title}", UNITS_DAMPING, cols),
        plot_frf(out_dir / "frf.png", f, ident.G, ident.G_std, ident.total_mass, ident.damping, cols,
                 ident.solid_mass, prediction, f"FRF G = a / f, delay {ident.delay_s * 1e3:.1f} ms removed {title}"),
    ]
    return paths
