"""core/geometry.py: the joint layout of a 6-UPU hexapod from its plates, the plate normals, the inertia and U-joint
limit checks, the actuator's derived lengths and the loaded Hexapod's home pose and digest. Expected values by hand
(circle points, 120-degree symmetry); the shipped geometry is read from the loaded Hexapod, never hard-coded."""
import dataclasses

import numpy as np
import pytest

from hexapod_ros.core.geometry import Actuator, check_inertia, joint_layout, plate_normals, ujoint_angle_limits

LAYOUT = dict(base_radius=0.5, platform_radius=0.3, pair_center_deg=90.0, base_separation_deg=20.0,
              platform_separation_deg=30.0, base_z=0.01, platform_z=-0.02, first_axis_angle_to_edge=np.radians(10))


def _rz(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def test_the_joints_lie_on_their_circles_in_pairs_with_threefold_symmetry():
    b, p, ab, cd = joint_layout(**LAYOUT)
    np.testing.assert_allclose(np.hypot(b[:, 0], b[:, 1]), 0.5)
    np.testing.assert_allclose(np.hypot(p[:, 0], p[:, 1]), 0.3)
    np.testing.assert_allclose(b[:, 2], 0.01)
    np.testing.assert_allclose(p[:, 2], -0.02)
    ang = np.degrees(np.arctan2(b[:, 1], b[:, 0])) % 360
    np.testing.assert_allclose(ang, [80, 100, 200, 220, 320, 340], atol=1e-9)    # pairs about 90 + 120 k
    for arr in (b, p, ab, cd):                                                     # a 120-degree turn maps i -> i+2
        np.testing.assert_allclose(arr[[2, 3, 4, 5, 0, 1]], arr @ _rz(120).T, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(ab, axis=1), 1.0)
    np.testing.assert_allclose(ab[:, 2], 0.0)
    np.testing.assert_allclose(cd[:, 2], 0.0)
    # each first axis is 10 degrees off the plate edge's tangent
    tangent = np.stack([-np.sin(np.radians(ang)), np.cos(np.radians(ang)), np.zeros(6)], 1)
    np.testing.assert_allclose(np.abs(np.sum(ab * tangent, 1)), np.cos(np.radians(10)), atol=1e-12)


def test_the_legs_zig_zag_between_neighbouring_platform_pairs():
    b, p, _, _ = joint_layout(**LAYOUT)
    pa = np.degrees(np.arctan2(p[:, 1], p[:, 0])) % 360
    pair_of_base = np.array([0, 0, 1, 1, 2, 2])
    pair_of_platform = np.round(((pa - 150.0) % 360) / 120.0).astype(int) % 3    # platform pairs at 150 + 120 k
    assert np.all(np.bincount(pair_of_platform, minlength=3) == 2)
    # the two legs of a base pair go to two different platform pairs
    for k in range(3):
        assert len(set(pair_of_platform[pair_of_base == k])) == 2


def test_plate_normals_point_along_the_actuators():
    ab, cd = plate_normals(0.0, 0.0, -1.0)                  # hanging platform (the towing tank)
    np.testing.assert_array_equal(ab, [0, 0, -1])
    np.testing.assert_array_equal(cd, [0, 0, 1])
    ab, cd = plate_normals(0.0, 0.0, 0.8)
    np.testing.assert_array_equal(ab, [0, 0, 1])
    np.testing.assert_array_equal(cd, [0, 0, -1])
    with pytest.raises(ValueError, match="plane of the base joints"):
        plate_normals(0.1, 0.1, 0.0)


def test_inertia_and_ujoint_limits_are_checked():
    np.testing.assert_array_equal(check_inertia(np.diag([1.0, 2.0, 3.0])), np.diag([1.0, 2.0, 3.0]))
    with pytest.raises(ValueError, match="symmetric"):
        check_inertia([[1, 0.5, 0], [0, 1, 0], [0, 0, 1]])
    with pytest.raises(ValueError, match="positive semi-definite"):
        check_inertia(np.diag([1.0, -1.0, 1.0]))
    np.testing.assert_allclose(ujoint_angle_limits([30, 45]), [np.pi / 6, np.pi / 4])
    for bad in ([0, 45], [30, 90], [-5, 10]):
        with pytest.raises(ValueError, match="between 0 and 90"):
            ujoint_angle_limits(bad)


def test_actuator_lengths_and_counts():
    a = Actuator(retracted_length=0.8, stroke=0.5, stroke_margin=0.02, max_speed=1.0, max_acceleration=9.0,
                 max_thrust=2000.0, screw_lead=0.01, max_motor_rpm=5000.0, encoder_counts_per_rev=10000)
    assert a.min_length == pytest.approx(0.82) and a.max_length == pytest.approx(1.28)
    assert a.counts_per_metre == pytest.approx(1e6)


def test_the_loaded_hexapod_home_pose_and_digest(hexapod):
    np.testing.assert_array_equal(hexapod.home_pose_in_base, [0, 0, hexapod.platform_home_z, 0, 0, 0])
    d = hexapod.digest()
    assert len(d) == 64 and d == hexapod.digest()
    other = dataclasses.replace(hexapod, source={**hexapod.source, "edited": True})
    assert other.digest() != d
    assert hexapod.actuator.min_length < hexapod.actuator.max_length
