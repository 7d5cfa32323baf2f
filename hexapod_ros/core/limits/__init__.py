"""The whole-trajectory safety check: the paper's "Simulate Motions" and "Check Constraints" (figure 4).

:func:`check_trajectory` takes a sampled trajectory of motion-datum poses and, at every sample, computes the
actuator lengths (eq. 6), speeds and accelerations, motor speeds, both U-joint angles of every actuator, the yoke
clearance of every U-joint (from the lookup table), and the actuator forces (eqs. 7 and 8). It returns a
:class:`SafetyReport` holding, per constraint, pass or fail, the worst value, its limit, when and where it occurs,
and the margin; a failing report also says what to change (the largest amplitude scale that would pass, or how much
slower the motion must be).

The platform is taken to be at rest, at the trajectory's first pose, before the first sample and at the last pose
after the last one: a trajectory that starts or ends moving is caught by the acceleration limit.

- :mod:`~hexapod_ros.core.limits.report`: the constraints and the report;
- :mod:`~hexapod_ros.core.limits.motions`: "Simulate Motions" in numpy (the reference of the compiled kernels);
- :mod:`~hexapod_ros.core.limits.evaluate`: every constraint at every sample with the compiled kernels;
- :mod:`~hexapod_ros.core.limits.scale`: the largest passing amplitude scale;
- :mod:`~hexapod_ros.core.limits.check`: :func:`check_trajectory`, the check with its advice.
"""
from hexapod_ros.core.limits.check import check_trajectory
from hexapod_ros.core.limits.evaluate import evaluate_trajectory
from hexapod_ros.core.limits.motions import (home_precondition, length_derivatives, motion_arrays, platform_loads,
                                             pose_derivatives, simulate_motions, static_constraints)
from hexapod_ros.core.limits.report import (CONSTRAINTS, UNSCALABLE, ConstraintResult, SafetyReport,
                                            TrajectoryError)
from hexapod_ros.core.limits.scale import ScaleSearch, margin_of, search_scale

__all__ = ["CONSTRAINTS", "ConstraintResult", "SafetyReport", "TrajectoryError", "check_trajectory",
           "evaluate_trajectory", "search_scale", "ScaleSearch", "margin_of", "UNSCALABLE", "motion_arrays",
           "pose_derivatives", "length_derivatives", "simulate_motions", "static_constraints", "platform_loads",
           "home_precondition"]
