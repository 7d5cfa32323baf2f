"""The lag of a measured pose stream behind its command: the delay ``d`` that best explains ``x(t) = c(t - d)``.

``pose_lag`` minimises the variance of the difference ``x(t_i) - c(t_i - d)`` over the channels given (a constant
offset, a calibration's bias, is no lag), with ``c`` interpolated linearly between its samples: first on a grid of ``step_s`` over ``[min_s, max_s]``, then by a
parabola through the best grid point and its neighbours. Times in seconds.
"""
from __future__ import annotations

import numpy as np

__all__ = ["pose_lag"]


def _cost(t, x, t_ref, x_ref, d) -> float:
    r = x - np.stack([np.interp(t - d, t_ref, x_ref[:, c]) for c in range(x.shape[1])], axis=1)
    r -= r.mean(axis=0)
    return float(np.mean(np.sum(r * r, axis=1)))


def pose_lag(t, x, t_ref, x_ref, *, min_s: float = -0.1, max_s: float = 0.3, step_s: float = 0.001) -> float:
    """The delay (s) of ``x`` (N, C) at times ``t`` (N,) behind ``x_ref`` (M, C) at increasing times ``t_ref``."""
    t, x = np.asarray(t, float), np.asarray(x, float).reshape(len(t), -1)
    t_ref, x_ref = np.asarray(t_ref, float), np.asarray(x_ref, float).reshape(len(t_ref), -1)
    if t.size < 3 or t_ref.size < 2:
        raise ValueError(f"a lag needs 3 or more samples and a reference of 2 or more, got {t.size} and {t_ref.size}")
    grid = np.arange(min_s, max_s + 0.5 * step_s, step_s)
    cost = np.array([_cost(t, x, t_ref, x_ref, d) for d in grid])
    k = int(np.clip(np.argmin(cost), 1, grid.size - 2))
    c0, c1, c2 = cost[k - 1:k + 2]
    curv = c0 - 2.0 * c1 + c2
    shift = 0.5 * (c0 - c2) / curv if curv > 0 else 0.0
    return float(grid[k] + np.clip(shift, -1.0, 1.0) * step_s)
