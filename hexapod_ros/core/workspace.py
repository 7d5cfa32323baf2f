"""Range of motion of each DOF from home, with the constraint that limits it (paper, Table 2).

Each DOF is moved alone from home, in each direction, until the first pose-only constraint fails: actuator stroke
(the limit switches), base or platform U-joint angles, or yoke clearance. The boundary is found by a scan followed
by bisection to ``tol``.
"""
from __future__ import annotations

import numpy as np

from hexapod_ros.contract import DOFS
from hexapod_ros.core.geometry import Hexapod
from hexapod_ros.core.kinematics import Datum
from hexapod_ros.core.limits import static_constraints

__all__ = ["range_of_motion", "LIMITED_BY"]

# constraint name in the check -> the word Table 2 and the --json output use
LIMITED_BY = {"stroke": "actuator", "ujoint_base": "ujoint", "ujoint_platform": "ujoint", "clearance": "clearance"}


def _first_failure(datum, k, values, table):
    poses = np.zeros((values.size, 6))
    poses[:, k] = values
    ok = static_constraints(datum, poses, table)
    all_ok = np.logical_and.reduce(list(ok.values()))
    if all_ok.all():
        return None, None
    i = int(np.argmax(~all_ok))
    failed = [name for name, arr in ok.items() if not arr[i]]
    return i, failed


def range_of_motion(hexapod: Hexapod, datum_in_platform=(0, 0, 0, 0, 0, 0), clearance_table=None,
                    max_translation: float = 1.0, max_rotation: float = np.radians(89), tol: float = 1e-6) -> dict:
    """Range of each DOF from home: ``{dof: {"max", "min", "max_limited_by", "min_limited_by",
    "max_constraint", "min_constraint"}}`` in metres and radians.

    ``*_limited_by`` uses Table 2's words (``actuator``, ``ujoint``, ``clearance``); ``*_constraint`` names the
    check that failed (``stroke``, ``ujoint_base``, ``ujoint_platform``, ``clearance``).
    """
    datum = Datum.of(hexapod, datum_in_platform)
    out = {}
    for k, dof in enumerate(DOFS):
        span = max_translation if k < 3 else max_rotation
        entry = {}
        for sign, key in ((1.0, "max"), (-1.0, "min")):
            grid = sign * np.linspace(0.0, span, 2001)
            i, failed = _first_failure(datum, k, grid, clearance_table)
            if i is None:
                entry[key], entry[f"{key}_limited_by"], entry[f"{key}_constraint"] = float(grid[-1]), "none", "none"
                continue
            if i == 0:
                raise ValueError(f"home itself violates {', '.join(failed)}: check the hexapod configuration")
            lo, hi = grid[i - 1], grid[i]
            while abs(hi - lo) > tol:
                mid = 0.5 * (lo + hi)
                j, f = _first_failure(datum, k, np.array([mid]), clearance_table)
                if j is None:
                    lo = mid
                else:
                    hi, failed = mid, f
            name = failed[0]
            entry[key] = float(lo)
            entry[f"{key}_limited_by"] = LIMITED_BY[name]
            entry[f"{key}_constraint"] = name
        out[dof] = entry
    return out
