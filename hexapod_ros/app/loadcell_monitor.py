"""The load cell's health for ``/diagnostics``: gaps in the raw stream, saturated gauges, axes beyond their rated
range, a stream that stopped, whether it is tared.

ROS-free; not thread-safe (the caller holds its lock). Times are ``time.monotonic()`` seconds.
"""
from __future__ import annotations

import numpy as np

from hexapod_ros.contract import GAUGE_CHANNELS, RAW_TOPIC, WRENCH_CHANNELS
from hexapod_ros.core.sample_gaps import GapCounter

__all__ = ["LoadcellMonitor", "STALE_S"]

#: a raw stream without a block for this long has stopped
STALE_S = 1.0


class LoadcellMonitor:
    """Counts the raw blocks (:class:`~hexapod_ros.core.sample_gaps.GapCounter`) and what the calibration flags in
    them; :meth:`report` gives the status of the last period (then starts the next one).

    Levels, first that applies: ERROR a gauge saturated in the period (cause ``saturation``) or no raw block for
    over :data:`STALE_S` (``stale``); WARN a gap in the period, an axis beyond its rated range in the period, not
    tared yet, or waiting for the first block; else OK."""

    def __init__(self) -> None:
        self.gaps = GapCounter()
        self.saturated_samples = 0
        self.last_raw_mono: float | None = None
        self._sat_gauges = np.zeros(6, dtype=bool)
        self._over_axes = np.zeros(6, dtype=bool)
        self._gap_in_period = False

    def push(self, first_index: int, saturated: np.ndarray, over_range: np.ndarray, mono_s: float) -> int:
        """A raw block's per-sample flags (n, 6) of saturated gauges and over-range axes, received at ``mono_s``;
        returns how many of its samples have a saturated gauge."""
        if self.gaps.push(first_index, saturated.shape[0]):
            self._gap_in_period = True
        self.last_raw_mono = mono_s
        n_sat = int(saturated.any(axis=1).sum())
        self.saturated_samples += n_sat
        self._sat_gauges |= saturated.any(axis=0)
        self._over_axes |= over_range.any(axis=0)
        return n_sat

    def fresh(self, now_mono: float) -> bool:
        """A raw block came within :data:`STALE_S` of ``now_mono``."""
        return self.last_raw_mono is not None and now_mono - self.last_raw_mono <= STALE_S

    def report(self, now_mono: float, tared: bool) -> tuple[str, str, str, list[str], list[str]]:
        """(level, message, error cause, saturated gauges, over-range axes) of the period; starts the next one."""
        stale = self.last_raw_mono is not None and now_mono - self.last_raw_mono > STALE_S
        sat = [GAUGE_CHANNELS[j] for j in np.flatnonzero(self._sat_gauges)]
        over = [WRENCH_CHANNELS[j] for j in np.flatnonzero(self._over_axes)]
        cause = ""
        if sat:
            level, message = "ERROR", f"saturated gauge(s) {sat}: wrench invalid in those samples"
            cause = "saturation"
        elif stale:
            level, message = "ERROR", f"no {RAW_TOPIC} block for over 1 s"
            cause = "stale"
        elif self._gap_in_period:
            level, message = "WARN", f"gap(s) in {RAW_TOPIC} ({self.gaps.gaps} so far)"
        elif over:
            level, message = "WARN", f"beyond the rated range on {over}"
        elif not tared:
            level, message = "WARN", "not tared yet (call ~/tare at home, at rest)"
        elif self.last_raw_mono is None:
            level, message = "WARN", f"waiting for {RAW_TOPIC}"
        else:
            level, message = "OK", "measuring"
        self._sat_gauges[:] = False
        self._over_axes[:] = False
        self._gap_in_period = False
        return level, message, cause, sat, over
