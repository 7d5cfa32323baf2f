"""The whole-trajectory safety check with advice: what fails, and what to change so that it passes (paper, figure 4).
"""
from __future__ import annotations

import numpy as np

from hexapod_ros.core.dynamics import Payload
from hexapod_ros.core.geometry import Hexapod
from hexapod_ros.core.kinematics import _as_poses
from hexapod_ros.core.limits.evaluate import evaluate_trajectory
from hexapod_ros.core.limits.report import SCALABLE, SafetyReport
from hexapod_ros.core.limits.scale import search_scale

__all__ = ["check_trajectory"]


def check_trajectory(hexapod: Hexapod, times, poses, *, datum_in_platform=(0, 0, 0, 0, 0, 0),
                     payload: Payload | None = None, external_wrench=None, start_pose=None,
                     clearance_table=None, advise: bool = True) -> SafetyReport:
    """Check a whole trajectory against every limit of ``hexapod`` (see :data:`~hexapod_ros.core.limits.CONSTRAINTS`).

    ``times`` (N,) s; ``poses`` (N, 6) datum poses relative to home; ``start_pose`` the platform's pose before the
    trajectory (default: home), which the first sample must match; ``external_wrench`` (N, 6) a load about the datum
    in its home axes (e.g. hydrodynamic). Raises :class:`~hexapod_ros.core.limits.TrajectoryError` for input that
    cannot be checked at all. With ``advise`` a failing report also says what to change: the largest amplitude
    scale that would pass, or how much slower the motion must be.
    """
    report = evaluate_trajectory(hexapod, times, poses, datum_in_platform=datum_in_platform, payload=payload,
                                 external_wrench=external_wrench, start_pose=start_pose,
                                 clearance_table=clearance_table)
    if advise and not report.passed:
        wrench = None if external_wrench is None else np.asarray(external_wrench, dtype=float)
        report.max_amplitude_scale, report.min_time_scale = _advice(
            hexapod, np.asarray(times, dtype=float), _as_poses(poses), report, datum_in_platform, payload, wrench,
            start_pose, clearance_table)
    return report


def _advice(hexapod, t, P, report, datum_in_platform, payload, wrench, start_pose, table):
    """The largest amplitude scale (about the start pose, at most 1) and smallest time stretch that would pass."""
    failed = {r.name for r in report.failed}
    if not failed <= SCALABLE or "start" in failed:
        return None, None
    start = np.zeros(6) if start_pose is None else _as_poses(start_pose)[0]
    kw = dict(datum_in_platform=datum_in_platform, payload=payload, external_wrench=wrench, start_pose=start_pose,
              clearance_table=table)
    found = search_scale(hexapod, t, P, kw, tol=1e-4, max_scale=1.0, center=start, known={1.0: report})
    scale = found.scale if found.scale > 0 else None

    def slower_passes(stretch):
        r = evaluate_trajectory(hexapod, t * stretch, P, **kw)
        # a slowed-down motion is resampled before it is sent: its sample rate is not the point here
        return all(res.passed for name, res in r.results.items() if name != "sample_rate")

    stretch = None
    if failed <= {"speed", "acceleration", "motor_speed", "thrust"} and "thrust" not in failed:
        lo_s, hi_s = 1.0, 64.0
        if slower_passes(hi_s):
            for _ in range(16):
                mid = 0.5 * (lo_s + hi_s)
                lo_s, hi_s = (lo_s, mid) if slower_passes(mid) else (mid, hi_s)
            stretch = hi_s
    return scale, stretch
