"""The run-time look-up of the yoke clearance: :class:`ClearanceTable`, bilinear interpolation of the FCL distance
on a square grid of joint angles (paper, Joint Kinematics / figure 3).

Exact properties used (proved in :func:`hexapod_ros.core.clearance.table.build_table` and
:meth:`ClearanceTable.error_bound`): the clearance depends on ``|alpha|`` and ``|beta|`` only, it is symmetric in the
two angles, ``c(alpha, beta) = c(beta, alpha)``, and it is Lipschitz, ``|c(a1, b1) - c(a2, b2)| <= r_max (|a1 - a2| +
|b1 - b2|)`` with ``r_max`` the largest distance of a yoke point from the cross centre, which bounds both the
interpolation error and the pruning of the table build. Plain numpy: no FCL, no files (the table's file and cache are
:mod:`hexapod_ros.io.clearance_file`).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from hexapod_ros.core.clearance.geometry import YokeGeometry, yoke_mesh

__all__ = ["ClearanceTable", "grid_intervals"]


def grid_intervals(step_deg: float, max_deg: float) -> int:
    """Number of grid intervals; the step must divide max_deg."""
    if isinstance(step_deg, bool) or not (isinstance(step_deg, (int, float)) and math.isfinite(step_deg)
                                          and step_deg > 0):
        raise ValueError(f"step_deg: expected a number > 0, got {step_deg!r}")
    if isinstance(max_deg, bool) or not (isinstance(max_deg, (int, float)) and math.isfinite(max_deg)
                                         and 0 < max_deg <= 180):
        raise ValueError(f"max_deg: expected a number in (0, 180], got {max_deg!r}")
    n = int(round(max_deg / step_deg))
    if n < 1 or abs(n * step_deg - max_deg) > 1e-9 * max(1.0, max_deg):
        raise ValueError(f"step_deg: {step_deg} does not divide max_deg {max_deg} into whole steps")
    if n > 20000:
        raise ValueError(f"step_deg: {step_deg} gives {n + 1} x {n + 1} nodes, too many")
    return n


class ClearanceTable:
    """Yoke clearance on a square grid of joint angles, with fast bilinear look-up (paper, Joint Kinematics /
    figure 3).

    Attributes
    ----------
    values : ndarray, shape (n + 1, n + 1), float64
        Clearance in metres at ``alpha = i * step_rad``, ``beta = j * step_rad``, indexed ``[i_alpha, i_beta]``;
        every node is the FCL result (0.0 where the yokes touch or overlap).
    step_rad : float
        Grid step, radians.
    step_deg : float
        Grid step, degrees (as asked for; part of the key).
    max_rad : float
        Largest tabulated angle, radians (``n * step_rad``).
    key : str
        :meth:`YokeGeometry.key` of the geometry and grid the table was built for.
    geometry : dict
        The yoke dimensions.
    built : bool
        True when :func:`load_or_build` built this table now, False when it was read from the cache.
    build_seconds : float
        Time the build took (from the file for a cached table).
    path : Path or None
        File the table was read from or saved to.
    """

    def __init__(self, values, step_deg: float, key: str, geometry: Mapping[str, Any] | None = None,
                 max_deg: float | None = None, build_seconds: float = float("nan")):
        values = np.array(values, dtype=np.float64)
        if values.ndim != 2 or values.shape[0] != values.shape[1] or values.shape[0] < 2:
            raise ValueError(f"values: expected a square 2-D array of at least 2 x 2 nodes, got {values.shape}")
        n = values.shape[0] - 1
        if max_deg is None:
            max_deg = n * step_deg
        if grid_intervals(float(step_deg), float(max_deg)) != n:
            raise ValueError(f"values: {values.shape} nodes do not match step_deg={step_deg}, max_deg={max_deg}")
        self.values = values
        self.values.setflags(write=False)
        self.step_deg = float(step_deg)
        self.max_deg = float(max_deg)
        self.max_rad = math.radians(self.max_deg)
        self.step_rad = self.max_rad / n
        self.key = str(key)
        self.geometry = dict(geometry) if geometry is not None else {}
        self.build_seconds = float(build_seconds)
        self.built = False
        self.fcl_calls = 0
        self.path: Path | None = None
        # Look-up form: per grid cell (i, j) the four coefficients of its bilinear patch,
        #   v(fa, fb) = c0 + fa c1 + fb (c2 + fa c3),  fa, fb in [0, 1] the position inside the cell,
        # stored as rows of a ((n + 1)^2, 4) array, so that one look-up gathers one 32-byte row (one np.take) instead
        # of four scattered values: the gathers, not the arithmetic, bound the speed. Row and column n are the
        # degenerate cells of the far edges (there fa = 0 or fb = 0), so no index needs clamping to n - 1.
        v = values
        coef = np.zeros((n + 1, n + 1, 4), dtype=np.float64)
        coef[:, :, 0] = v
        coef[:n, :, 1] = v[1:, :] - v[:-1, :]
        coef[:, :n, 2] = v[:, 1:] - v[:, :-1]
        coef[:n, :n, 3] = v[1:, 1:] - v[1:, :-1] - v[:-1, 1:] + v[:-1, :-1]
        self._coef = coef.reshape((n + 1) * (n + 1), 4)
        self._n = n
        self._inv_step = 1.0 / self.step_rad

    @property
    def shape(self) -> tuple[int, int]:
        return self.values.shape

    def __repr__(self) -> str:
        return (f"ClearanceTable({self.values.shape[0]}x{self.values.shape[1]} nodes, step {self.step_deg} deg, "
                f"key {self.key}, min {self.values.min() * 1e3:.3f} mm)")

    _CHUNK = 1 << 14  # elements per pass: keeps every temporary in the CPU cache

    def lookup(self, alpha, beta) -> np.ndarray:
        """Bilinear interpolation of the clearance at joint angles (alpha, beta), vectorised over any shape.

        Uses ``|alpha|`` and ``|beta|`` (the clearance depends on the magnitudes only). Angles beyond the table's
        ``max_rad`` (90 degrees by default), infinities included, are clamped to the edge: they get the edge's value,
        which is not an extrapolation. NaN angles give NaN.

        Parameters
        ----------
        alpha, beta : array_like
            Radians; broadcast together (e.g. (N, 12) arrays of a trajectory's joints).

        Returns
        -------
        ndarray, float64
            Metres, of the broadcast shape (a 0-d array for scalars).

        Notes
        -----
        The interpolation is exact at the nodes and within the bound of :meth:`error_bound` in between. The work is
        done in chunks of ``_CHUNK`` elements with preallocated buffers, so that all temporaries stay in the CPU
        cache; some 30 million look-ups per second on one core for random angles, more for smooth trajectories.
        """
        a = np.asarray(alpha, dtype=np.float64)
        b = np.asarray(beta, dtype=np.float64)
        if a.shape != b.shape:
            a, b = np.broadcast_arrays(a, b)
        shape = a.shape
        a = a.reshape(-1)
        b = b.reshape(-1)
        size = a.size
        out = np.empty(size, dtype=np.float64)
        chunk = self._CHUNK
        m = min(size, chunk)
        ta, tb, fi, fj, r = (np.empty(m) for _ in range(5))
        k = np.empty(m, dtype=np.intp)
        g = np.empty((m, 4))
        coef, inv, n = self._coef, self._inv_step, self._n
        tmax, width = float(n), float(n + 1)
        with np.errstate(invalid="ignore"):
            for s in range(0, size, chunk):
                e = min(s + chunk, size)
                L = e - s
                ta_, tb_, fi_, fj_, r_, k_, g_ = ta[:L], tb[:L], fi[:L], fj[:L], r[:L], k[:L], g[:L]
                o = out[s:e]
                np.abs(a[s:e], out=ta_)
                np.multiply(ta_, inv, out=ta_)
                np.minimum(ta_, tmax, out=ta_)  # grid units, clamped to the edge (NaN stays NaN)
                np.abs(b[s:e], out=tb_)
                np.multiply(tb_, inv, out=tb_)
                np.minimum(tb_, tmax, out=tb_)
                np.floor(ta_, out=fi_)  # cell index 0..n
                np.subtract(ta_, fi_, out=ta_)  # position in the cell, 0..1 (0 on the far edge)
                np.floor(tb_, out=fj_)
                np.subtract(tb_, fj_, out=tb_)
                np.multiply(fi_, width, out=fi_)
                np.add(fi_, fj_, out=fi_)  # flat cell index, an exact integer in float64
                np.copyto(k_, fi_, casting="unsafe")  # NaN gives a junk index: clipped below, and the result is NaN
                np.take(coef, k_, axis=0, out=g_, mode="clip")
                np.multiply(g_[:, 3], ta_, out=r_)
                np.add(r_, g_[:, 2], out=r_)
                np.multiply(r_, tb_, out=r_)
                np.multiply(g_[:, 1], ta_, out=o)
                np.add(o, g_[:, 0], out=o)
                np.add(o, r_, out=o)
        return out.reshape(shape)

    __call__ = lookup

    def error_bound(self) -> float:
        """A proved bound (metres) on ``|lookup(a, b) - clearance_direct(geom, a, b)|`` for angles within the table.

        Turning the moving yoke by ``da`` about u and ``db`` about v moves each of its points by at most
        ``r_max (|da| + |db|)`` (rotations about axes through the cross centre; ``r_max`` is the largest distance of
        a mesh vertex from the centre), and the distance between two bodies changes by at most the largest
        displacement, so the clearance (also after clipping at 0) is Lipschitz with that constant. Bilinear
        interpolation at fractions (s, t) of a cell is a weighted mean of the four corner values, so its error is at
        most ``r_max h (2 s (1 - s) + 2 t (1 - t)) <= r_max h`` for the grid step ``h``: about 1.0 mm at 1 degree and
        0.1 mm at the paper's 0.1 degree with the default yokes. Actual errors are far smaller (the clearance is
        smooth except where the nearest pair of features changes).
        """
        if not self.geometry:
            raise ValueError("error_bound: the table has no geometry")
        verts, _ = yoke_mesh(YokeGeometry.from_mapping(self.geometry, where="table geometry"))
        return float(np.linalg.norm(verts, axis=1).max()) * self.step_rad
