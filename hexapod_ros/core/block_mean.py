"""The mean of every ``n`` samples of a stream that arrives in blocks of any length (a viewer's decimation)."""
from __future__ import annotations

import numpy as np

__all__ = ["BlockMean"]


class BlockMean:
    """Means of consecutive runs of ``n`` samples, carried across block boundaries.

    :meth:`push` takes a block (m, channels) whose first sample is at ``t0_ns`` at ``rate`` and returns the means
    completed by it, each as (time of the middle of its ``n`` samples in ns, mean (channels,)). The middle is
    ``t_first + (n - 1) / 2 / rate``, ``t_first`` the time of the run's first sample. Not thread-safe."""

    def __init__(self, n: int, channels: int = 6):
        if int(n) != n or n < 1:
            raise ValueError(f"BlockMean: n must be a whole number >= 1, got {n!r}")
        self.n = int(n)
        self._acc = np.zeros(int(channels))
        self._count = 0
        self._t0_ns = 0

    def push(self, block, t0_ns: int, rate: float) -> list[tuple[int, np.ndarray]]:
        d, out = self.n, []
        i, m = 0, block.shape[0]
        while i < m:
            if self._count == 0:
                self._t0_ns = t0_ns + int(round(i / rate * 1e9))
            take = min(d - self._count, m - i)
            self._acc += block[i:i + take].sum(axis=0)
            self._count += take
            i += take
            if self._count == d:
                out.append((self._t0_ns + int(round((d - 1) / 2.0 / rate * 1e9)), self._acc / d))
                self._acc[:] = 0.0
                self._count = 0
        return out
