"""Point-to-point moves in pose space: minimum-jerk profiles, as short as the limits allow.

A move from pose A to pose B follows the straight line in pose space with the minimum-jerk time law
s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 (tau = t / T), which starts and ends at rest with zero acceleration. Its peak
speed is 1.875 D / T and its peak acceleration 5.7735 D / T^2 for a distance D, which gives the first guess of the
shortest duration from each actuator's length change; the whole-trajectory check then confirms it (the mapping from
pose to length is not linear), stretching the move until it passes or until only pose limits remain.
"""
from __future__ import annotations

import numpy as np

from hexapod_ros.core.geometry import Hexapod
from hexapod_ros.core.kinematics import Datum, _as_poses, inverse_kinematics
from hexapod_ros.core.limits import SafetyReport, check_trajectory

__all__ = ["minimum_jerk", "plan_sequence"]

PEAK_SPEED = 1.875  # max ds/dtau of the minimum-jerk profile
PEAK_ACCEL = 10.0 / np.sqrt(3.0)  # max d2s/dtau2 = 5.7735
_RATE_LIMITED = {"speed", "acceleration", "motor_speed", "thrust", "continuity"}


def minimum_jerk(tau):
    """The minimum-jerk time law s(tau) for tau in [0, 1] (clipped outside)."""
    tau = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    return tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau ** 2)


def _move(a, b, duration, rate):
    n = max(2, int(np.ceil(duration * rate)) + 1)
    tau = np.linspace(0.0, 1.0, n)
    return tau * (n - 1) / rate, a + (b - a) * minimum_jerk(tau)[:, None]


def shortest_duration(hexapod: Hexapod, datum: Datum, a, b, margin: float = 1.05) -> float:
    """First guess of the shortest minimum-jerk duration between poses a and b from the actuator limits."""
    L = inverse_kinematics(datum, np.stack([a, b]))
    d = float(np.abs(L[1] - L[0]).max())
    act = hexapod.actuator
    v = min(act.max_speed, act.max_motor_rpm * act.screw_lead / 60.0)
    return margin * max(PEAK_SPEED * d / v, np.sqrt(PEAK_ACCEL * d / act.max_acceleration), 1e-3)


def plan_sequence(hexapod: Hexapod, waypoints, *, start_pose=None, sample_rate: float = 1000.0,
                  duration: float = 0.0, datum_in_platform=(0, 0, 0, 0, 0, 0), payload=None,
                  clearance_table=None, max_stretch: int = 12):
    """Minimum-jerk moves from ``start_pose`` (default home) through each of ``waypoints`` (K, 6), stopping at each.

    ``duration`` > 0 fixes the time of every move; 0 picks, per move, the shortest that passes the rate limits.
    Returns ``(times, poses, report)``; the report is the check of the whole sequence (it may fail on pose limits,
    which no timing can fix, or when a fixed duration is too short).
    """
    W = _as_poses(waypoints, "waypoints")
    start = np.zeros(6) if start_pose is None else _as_poses(start_pose, "start_pose")[0]
    if sample_rate <= 0 or not np.isfinite(sample_rate):
        raise ValueError(f"sample_rate: expected a positive number of Hz, got {sample_rate!r}")
    datum = Datum.of(hexapod, datum_in_platform)
    times, poses = [np.zeros(1)], [start[None]]
    t_end, here = 0.0, start
    for target in W:
        if np.allclose(target, here, atol=1e-12):
            continue
        T = duration if duration > 0 else shortest_duration(hexapod, datum, here, target)
        for _ in range(max_stretch if duration <= 0 else 1):
            tm, pm = _move(here, target, T, sample_rate)
            rep = check_trajectory(hexapod, tm, pm, datum_in_platform=datum_in_platform, payload=payload,
                                   start_pose=here, clearance_table=clearance_table, advise=False)
            if rep.passed or not ({r.name for r in rep.failed} & _RATE_LIMITED):
                break
            T *= 1.15
        times.append(t_end + tm[1:])
        poses.append(pm[1:])
        t_end += tm[-1]
        here = target
    t = np.concatenate(times)
    P = np.concatenate(poses)
    if t.size < 2:  # already there: hold for one sample
        t, P = np.array([0.0, 1.0 / sample_rate]), np.repeat(start[None], 2, 0)
    report: SafetyReport = check_trajectory(hexapod, t, P, datum_in_platform=datum_in_platform, payload=payload,
                                            start_pose=start, clearance_table=clearance_table)
    return t, P, report
