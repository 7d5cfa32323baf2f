"""core/workspace.py: each DOF's range of motion from home and the constraint that ends it (paper, Table 2). Where
the stroke ends a range, the boundary is checked against leg lengths computed independently (test/reference.py);
the shipped geometry is read from the loaded Hexapod, never hard-coded."""
import dataclasses

import numpy as np
import pytest

import reference as ref
from hexapod_ros.contract import DOFS
from hexapod_ros.core.workspace import LIMITED_BY, range_of_motion

TOL = 1e-6


@pytest.fixture(scope="module")
def rom(hexapod):
    return range_of_motion(hexapod, tol=TOL)


def test_every_dof_has_a_range_about_home_with_a_named_limit(rom):
    assert list(rom) == list(DOFS)
    for dof, e in rom.items():
        assert e["min"] < 0.0 < e["max"], (dof, e)
        for key in ("max", "min"):
            assert e[f"{key}_constraint"] in LIMITED_BY, (dof, e)
            assert e[f"{key}_limited_by"] == LIMITED_BY[e[f"{key}_constraint"]]


def test_a_range_ended_by_the_stroke_ends_where_a_leg_reaches_its_end(hexapod, rom):
    act, checked = hexapod.actuator, 0
    for k, (dof, e) in enumerate(rom.items()):
        for key in ("max", "min"):
            if e[f"{key}_constraint"] != "stroke":
                continue
            inside, outside = np.zeros((1, 6)), np.zeros((1, 6))
            inside[0, k] = e[key]
            outside[0, k] = e[key] + np.sign(e[key]) * 3 * TOL
            L_in, L_out = ref.lengths(hexapod, inside)[0], ref.lengths(hexapod, outside)[0]
            assert act.min_length - 1e-9 <= L_in.min() and L_in.max() <= act.max_length + 1e-9, (dof, key)
            assert L_out.min() < act.min_length or L_out.max() > act.max_length, (dof, key)
            checked += 1
    assert checked >= 2


def _mirrored(points, axis):
    m = points.copy()
    m[:, axis] *= -1
    return all(np.min(np.linalg.norm(points - q, axis=1)) < 1e-9 for q in m)


def test_a_mirror_plane_of_the_joints_gives_symmetric_ranges(hexapod, rom):
    """Joints mirror-symmetric about the x-z plane (y -> -y): y, roll and yaw reach as far each way; about the y-z
    plane: x, pitch and yaw."""
    found = 0
    for axis, dofs in ((1, ("y", "roll", "yaw")), (0, ("x", "pitch", "yaw"))):
        sets = (hexapod.base_joints, hexapod.platform_joints, np.vstack([hexapod.ab_axis, -hexapod.ab_axis]),
                np.vstack([hexapod.cd_axis, -hexapod.cd_axis]))       # U-joint axes: a direction either way
        if all(_mirrored(pts, axis) for pts in sets):
            found += 1
            for dof in dofs:
                assert rom[dof]["max"] == pytest.approx(-rom[dof]["min"], abs=10 * TOL), (dof, rom[dof])
    if not found:
        pytest.skip("the configured joints have no mirror plane through z")


def test_a_home_that_violates_a_limit_is_named(hexapod):
    short = dataclasses.replace(hexapod, actuator=dataclasses.replace(hexapod.actuator, retracted_length=10.0))
    with pytest.raises(ValueError, match="home itself violates stroke"):
        range_of_motion(short)
