"""app.robot_description: the URDF is a tree a robot_state_publisher takes, and its joint positions put each leg's
rod tip on its platform joint and the platform where the kinematics (eq. 5, 6) say."""
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from hexapod_ros.app.robot_description import joint_names, joint_positions, urdf
from hexapod_ros.core.kinematics import Datum, inverse_kinematics, pose_matrix
from hexapod_ros.io.hexapod_file import load_hexapod

HEX = load_hexapod()


def _axis_transform(kind, axis, q):
    T = np.eye(4)
    a = np.asarray(axis, float)
    if kind == "prismatic":
        T[:3, 3] = a * q
    elif kind == "revolute":
        K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        T[:3, :3] = np.eye(3) + np.sin(q) * K + (1 - np.cos(q)) * K @ K  # Rodrigues
    return T


def _forward(tree, positions):
    """Each link's pose in the root, walking the URDF's joints (origin, then the joint's motion)."""
    joints = {j.find("child").get("link"): j for j in tree.iter("joint")}
    poses = {}

    def pose(link):
        if link not in joints:
            return np.eye(4)
        if link not in poses:
            j = joints[link]
            o = j.find("origin")
            xyz = [float(v) for v in (o.get("xyz") if o is not None else "0 0 0").split()]
            rpy = [float(v) for v in (o.get("rpy", "0 0 0") if o is not None else "0 0 0").split()]
            axis = [float(v) for v in j.find("axis").get("xyz").split()] if j.find("axis") is not None else [1, 0, 0]
            poses[link] = pose(j.find("parent").get("link")) @ pose_matrix(xyz + rpy) @ \
                _axis_transform(j.get("type"), axis, positions.get(j.get("name"), 0.0))
        return poses[link]
    return {link: pose(link) for link in [l.get("name") for l in tree.iter("link")]}


def test_the_urdf_is_one_tree_with_every_joint_named():
    tree = ET.fromstring(urdf(HEX))
    links = [l.get("name") for l in tree.iter("link")]
    children = [j.find("child").get("link") for j in tree.iter("joint")]
    assert len(set(links)) == len(links) and len(set(children)) == len(children)
    assert [l for l in links if l not in children] == ["base"]  # one root
    moving = [j.get("name") for j in tree.iter("joint") if j.get("type") != "fixed"]
    assert sorted(moving) == sorted(joint_names()) and len(joint_names()) == 6 + 12 + 6


@pytest.mark.parametrize("pose", [[0, 0, 0, 0, 0, 0], [0.03, -0.02, 0.04, 0.05, -0.04, 0.08],
                                  [-0.05, 0.04, -0.03, -0.06, 0.05, -0.1]])
def test_the_joint_positions_close_every_leg_on_its_platform_joint(pose):
    datum = Datum.of(HEX)
    lengths = inverse_kinematics(datum, np.array([pose], float))[0]
    q, found = joint_positions(HEX, lengths)
    np.testing.assert_allclose(found, pose, atol=1e-9)
    links = _forward(ET.fromstring(urdf(HEX)), dict(zip(joint_names(), q)))
    T = datum.platform_pose_in_base(np.array([pose], float))[0]
    np.testing.assert_allclose(links["platform"], T, atol=1e-9)  # the platform where eq. 5 puts it
    p = HEX.platform_joints @ T[:3, :3].T + T[:3, 3]
    for i in range(6):
        np.testing.assert_allclose(links[f"leg{i + 1}_rod"][:3, 3], p[i], atol=1e-9)  # the rod's tip on p_i
        assert q[18 + i] == pytest.approx(lengths[i], abs=1e-12)  # a_i is the actuator length


def test_the_view_keeps_its_rate_by_the_samples_clock_and_counts_bad_lengths():
    from hexapod_ros.app.rig_view import RigView
    view = RigView(HEX, rate_hz=10.0)
    home = inverse_kinematics(Datum.of(HEX), np.zeros((1, 6)))[0]
    out = [view.on_feedback(k * 50_000_000, 1000.0, np.tile(home, (50, 1))) for k in range(20)]  # 1 s in 50 ms blocks
    stamps = [o[0] for o in out if o is not None]
    assert len(stamps) == 10 and np.all(np.diff(stamps) >= 100_000_000)  # 10 Hz of the samples' clock
    s, q, T = next(o for o in out if o is not None)
    np.testing.assert_allclose(T, Datum.of(HEX).platform_pose_in_base(np.zeros((1, 6)))[0], atol=1e-9)
    assert view.on_feedback(5 * 10**9, 1000.0, np.full((1, 6), np.nan)) is None  # no pose: counted, not raised
    assert view.stats["kinematics_failures"] == 1 and "lengths" in view.stats["last_error"]
    stamp, C = view.on_setpoint(0, 1000.0, np.array([[0.01, 0, 0, 0, 0, 0]]))
    np.testing.assert_allclose(C[:3, 3] - T[:3, 3], [0.01, 0, 0], atol=1e-12)
