"""When the load cell may be tared: the platform at rest at home (:class:`RestDetector`, from the commanded
poses), and the tare window (:class:`TareGuard`: the last ``window_s`` seconds of raw gauge voltages, none
saturated, enough of them, all after the platform settled). The bias is then their mean (W = s X C (V - bias)).

ROS-free; not thread-safe: the caller holds its lock around the ``push_*`` calls and :meth:`TareGuard.snapshot`,
and decides outside it (:meth:`TareGuard.decide` works on the snapshot).
"""
from __future__ import annotations

import collections
import copy
from dataclasses import dataclass
from typing import Callable

import numpy as np

from hexapod_ros.contract import GAUGE_CHANNELS, RAW_TOPIC

__all__ = ["RestDetector", "TareGuard", "TareWindow", "TareRefused"]


class TareRefused(Exception):
    """The tare is not allowed now; the message says why."""


class RestDetector:
    """The platform's rest at home as known from its setpoints (the commanded poses of the motion datum, each
    sample due at its stamp): moving until the due time of the last sample farther than ``home_tolerance`` from
    home (any DOF), settling for ``settle_s`` after it; away from home when the last commanded pose is. Before any
    setpoint the platform is taken to be at rest at home."""

    def __init__(self, home_tolerance: float, settle_s: float):
        self.home_tolerance = float(home_tolerance)
        self.settle_ns = int(settle_s * 1e9)
        self.away_until_ns = -1  # due time of the last setpoint sample away from home (-1: none yet)
        self.last_pose_home = True

    def push(self, t0_ns: int, rate: float, poses: np.ndarray) -> None:
        """A block of setpoints (n, 6), the first due at ``t0_ns``, at ``rate``."""
        if poses.shape[0] == 0:
            return
        away = np.flatnonzero((np.abs(poses) > self.home_tolerance).any(axis=1))
        if away.size:
            t_last = t0_ns + int(round(away[-1] / float(rate) * 1e9))
            self.away_until_ns = max(self.away_until_ns, t_last)
        self.last_pose_home = not (np.abs(poses[-1]) > self.home_tolerance).any()

    def settled_at(self, t_ns: int) -> bool:
        """True when ``t_ns`` is ``settle_s`` or more after the last motion (or there was none)."""
        return self.away_until_ns < 0 or t_ns >= self.away_until_ns + self.settle_ns

    def state(self, now_ns: int) -> tuple[bool, str]:
        """(at rest at home, why not) at ``now_ns``."""
        away, now = self.away_until_ns, now_ns
        if away >= 0 and now <= away:
            return False, f"platform moving (its setpoints leave home until {(away - now) * 1e-9:.3f} s from now)"
        if not self.last_pose_home:
            return False, "platform not at home (the last setpoint is away from home)"
        if not self.settled_at(now):
            return False, f"platform settling ({(away + self.settle_ns - now) * 1e-9:.3f} s left of tare.settle_s)"
        return True, ""


@dataclass(frozen=True)
class TareWindow:
    """The samples a tare averages: ``volts`` (n, 6), the window ending at ``t_end_ns``, at ``rate``."""

    volts: np.ndarray
    t_end_ns: int
    rate: float


class TareGuard:
    """The recent raw blocks (``window_s`` + 1 s of them) and the rest detector; :meth:`decide` gives the tare
    window or raises :class:`TareRefused` saying why not (moving, away from home, settling, no recent data, a
    saturated gauge in the window, too few samples, the window overlapping the last motion plus ``settle_s``)."""

    def __init__(self, window_s: float, settle_s: float, home_tolerance: float):
        self.window_s = float(window_s)
        self.rest = RestDetector(home_tolerance, settle_s)
        self._recent: collections.deque = collections.deque()  # (t0_ns, rate, volts (n, 6))
        self._keep_ns = int((self.window_s + 1.0) * 1e9)

    def push_raw(self, t0_ns: int, rate: float, volts: np.ndarray) -> None:
        """A raw block, its first sample at ``t0_ns``; blocks older than ``window_s`` + 1 s are dropped."""
        self._recent.append((t0_ns, rate, volts))
        while len(self._recent) > 1 and self._recent[0][0] < t0_ns - self._keep_ns:
            self._recent.popleft()

    def push_setpoint(self, t0_ns: int, rate: float, poses: np.ndarray) -> None:
        self.rest.push(t0_ns, rate, poses)

    def snapshot(self) -> tuple[list, RestDetector]:
        """What :meth:`decide` needs, copied (take it under the lock that guards the pushes)."""
        return list(self._recent), copy.copy(self.rest)

    def decide(self, snapshot: tuple[list, RestDetector], now_ns: int, raw_fresh: bool,
               saturated: Callable[[np.ndarray], np.ndarray]) -> TareWindow:
        """The tare window at ``now_ns`` from a :meth:`snapshot`; ``raw_fresh``: a raw block came in the last
        second; ``saturated(volts)`` the (n, 6) flags of gauges at their range."""
        recent, rest = snapshot
        at_rest, why = rest.state(now_ns)
        if not at_rest:
            raise TareRefused(why)
        if not recent or not raw_fresh:
            raise TareRefused(f"no recent {RAW_TOPIC} data")
        t_end = recent[-1][0] + int(round(len(recent[-1][2]) / recent[-1][1] * 1e9))
        t_from = t_end - int(self.window_s * 1e9)
        parts = []
        for t0, rate, V in recent:
            t = t0 + np.round(np.arange(len(V)) / rate * 1e9).astype(np.int64)
            sel = t >= t_from
            if sel.any():
                parts.append((t[sel], V[sel]))
        t_all = np.concatenate([t for t, _ in parts])
        V_all = np.concatenate([v for _, v in parts])
        rate = recent[-1][1]
        sat = saturated(V_all).any(axis=0)
        if sat.any():
            raise TareRefused(f"gauge(s) {[GAUGE_CHANNELS[j] for j in np.flatnonzero(sat)]} saturated in the "
                              "tare window")
        need = int(np.floor(self.window_s * rate * 0.99))
        if V_all.shape[0] < max(need, 1):
            raise TareRefused(f"too few samples ({V_all.shape[0]} of {need} in tare.window_s: the stream just "
                              "started or lost samples)")
        if not rest.settled_at(int(t_all[0])):
            raise TareRefused("platform settling (the tare window overlaps the last motion plus tare.settle_s)")
        return TareWindow(V_all, t_end, rate)
