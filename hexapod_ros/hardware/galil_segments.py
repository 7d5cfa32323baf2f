"""A trajectory onto the contour segment grid ``t_k = k * segment_s``: one function, :func:`resample`, with
``exact`` naming the one semantic difference between its two users.

- ``exact=False`` (the bridge's gate and ``ContourStreamer.run(sample_rate=...)``): the controller's *true* segment
  (2**DT x TM x 1000/1024 us, :mod:`~.galil_timebase`) is in general no whole number of samples of the planned rate,
  so the grid points are linear interpolations of the lengths (the controller interpolates linearly within a
  segment too) and the end is held to the next grid point.
- ``exact=True`` (:func:`decimate`): the segment must be a whole number ``k`` of samples and the trajectory end on a
  segment boundary (else ValueError); the grid points are then samples, and the samples themselves are kept (every
  k-th), bit for bit.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["resample", "decimate"]


def resample(lengths, sample_rate: float, segment_s: float, *, exact: bool = False) -> np.ndarray:
    """A trajectory (N, 6) at ``sample_rate`` Hz onto the contour segment grid ``t_k = k * segment_s``, k = 0..K.

    By linear interpolation of the lengths (the controller interpolates linearly within a segment too). K is the
    least with ``K * segment_s >= (N - 1) / sample_rate``: the grid points past the last sample hold it, so the
    last point is the last sample and the motion ends at most one segment after plan (CD ...=n can only shorten a
    segment to 2**n samples, which would not in general land on the end).

    ``exact``: every k-th sample kept as it is (a decimation), k = ``segment_s * sample_rate`` a whole number;
    ValueError when it is not or when the trajectory does not end on a segment boundary."""
    step = segment_s * sample_rate  # samples per segment
    if exact:
        if abs(step - round(step)) > 1e-9 or round(step) < 1:
            raise ValueError(f"segment {segment_s} s is not a whole number of samples at {sample_rate} Hz")
        k = int(round(step))
        L = np.asarray(lengths, float)
        idx = np.arange(0, len(L), k)
        if idx[-1] != len(L) - 1 and (len(L) - 1) % k:
            raise ValueError("trajectory length does not end on a segment boundary")
        return L[idx]
    L = np.asarray(lengths, float)
    if L.ndim != 2 or L.shape[0] < 2:
        raise ValueError(f"trajectory must be (N >= 2, k) lengths, got {L.shape}")
    if not (sample_rate > 0 and segment_s > 0 and math.isfinite(sample_rate) and math.isfinite(segment_s)):
        raise ValueError(f"sample_rate {sample_rate!r} and segment_s {segment_s!r} must be finite and > 0")
    last = L.shape[0] - 1
    k_end = max(1, int(math.ceil(last / sample_rate / segment_s - 1e-9)))
    x = np.minimum(np.arange(k_end + 1) * (segment_s * sample_rate), last)  # grid points, in samples
    i = np.minimum(np.floor(x).astype(np.int64), last - 1)
    f = (x - i)[:, None]
    out = L[i] * (1.0 - f) + L[i + 1] * f
    out[-1] = L[-1]
    return out


def decimate(lengths, sample_rate: float, segment_s: float) -> np.ndarray:
    """Keep every k-th sample of a trajectory at ``sample_rate`` so that samples are ``segment_s`` apart (k integer):
    :func:`resample` with ``exact=True``."""
    return resample(lengths, sample_rate, segment_s, exact=True)
