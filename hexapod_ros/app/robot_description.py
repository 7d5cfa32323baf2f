"""The rig as a robot description: a URDF of the base, the six legs and the platform, and its joint positions.

A Stewart platform is a closed chain; a URDF is a tree. So the platform hangs from ``base`` on six virtual joints
(``platform_x``, ``platform_y``, ``platform_z`` prismatic, then ``platform_yaw``, ``platform_pitch``,
``platform_roll`` revolute: eq. 5's R = Rz Ry Rx, the pose in ``base``), and each leg ``i`` hangs from its base
joint centre b_i on ``leg<i>_yaw`` (about z) and ``leg<i>_pitch`` (about the turned y) with a prismatic joint
``a<i>`` along its axis whose position is the actuator length (joint centre to joint centre, eq. 6): the rod's tip
is then the platform joint p_i. :func:`joint_positions` gives all of them from the actuator lengths (forward
kinematics), so robot_state_publisher, RViz or Foxglove draw the rig from ``/joint_states`` alone.
"""
from __future__ import annotations

from xml.sax.saxutils import quoteattr

import numpy as np

from hexapod_ros.contract import ACTUATOR_CHANNELS, SETPOINT_FRAME
from hexapod_ros.core.geometry import Hexapod
from hexapod_ros.core.kinematics import Datum, forward_kinematics, matrix_to_pose

__all__ = ["urdf", "joint_positions", "leg_angles", "PLATFORM_JOINTS", "joint_names"]

#: the platform's virtual joints, in chain order from ``base`` (their positions: x y z yaw pitch roll)
PLATFORM_JOINTS = ("platform_x", "platform_y", "platform_z", "platform_yaw", "platform_pitch", "platform_roll")
_PLATFORM_AXES = ((1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 1), (0, 1, 0), (1, 0, 0))


def joint_names() -> list[str]:
    """Every moving joint of :func:`urdf`: the platform's six, then each leg's yaw, pitch and length."""
    legs = [f"leg{i + 1}_{k}" for i in range(6) for k in ("yaw", "pitch")]
    return list(PLATFORM_JOINTS) + legs + list(ACTUATOR_CHANNELS)


def _v(x) -> str:
    return " ".join(f"{float(c):.9g}" for c in x)


def urdf(hexapod: Hexapod, name: str = "hexapod") -> str:
    """The URDF text (see the module docstring); plate radii from the joint circles, rods 25 mm thick."""
    rb = float(np.max(np.linalg.norm(hexapod.base_joints[:, :2], axis=1)))
    rp = float(np.max(np.linalg.norm(hexapod.platform_joints[:, :2], axis=1)))
    out = ['<?xml version="1.0"?>', f"<robot name={quoteattr(name)}>",
           f'  <link name="{SETPOINT_FRAME}"><visual><geometry><cylinder radius="{rb * 1.1:.4g}" length="0.02"/>'
           f'</geometry></visual></link>']
    parent = SETPOINT_FRAME
    for j, axis in zip(PLATFORM_JOINTS, _PLATFORM_AXES):
        child = "platform" if j == PLATFORM_JOINTS[-1] else f"{j}_link"
        kind = "prismatic" if j in PLATFORM_JOINTS[:3] else "revolute"
        lim = "-2 2" if kind == "prismatic" else "-3.1416 3.1416"
        lo, hi = lim.split()
        if child != "platform":
            out.append(f'  <link name="{child}"/>')
        out.append(f'  <joint name="{j}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
                   f'<axis xyz="{_v(axis)}"/><limit lower="{lo}" upper="{hi}" effort="0" velocity="10"/></joint>')
        parent = child
    out.append(f'  <link name="platform"><visual><geometry><cylinder radius="{rp * 1.1:.4g}" length="0.02"/>'
               f'</geometry></visual></link>')
    L = hexapod.actuator
    for i in range(6):
        n = i + 1
        out += [f'  <link name="leg{n}_yaw_link"/>',
                f'  <joint name="leg{n}_yaw" type="revolute"><parent link="{SETPOINT_FRAME}"/>'
                f'<child link="leg{n}_yaw_link"/><origin xyz="{_v(hexapod.base_joints[i])}" rpy="0 0 0"/>'
                f'<axis xyz="0 0 1"/><limit lower="-3.1416" upper="3.1416" effort="0" velocity="10"/></joint>',
                f'  <link name="leg{n}_cylinder"><visual><origin xyz="0 0 0.15"/><geometry>'
                f'<cylinder radius="0.02" length="0.3"/></geometry></visual></link>',
                f'  <joint name="leg{n}_pitch" type="revolute"><parent link="leg{n}_yaw_link"/>'
                f'<child link="leg{n}_cylinder"/><axis xyz="0 1 0"/>'
                f'<limit lower="-3.1416" upper="3.1416" effort="0" velocity="10"/></joint>',
                f'  <link name="leg{n}_rod"><visual><origin xyz="0 0 -0.15"/><geometry>'
                f'<cylinder radius="0.0125" length="0.3"/></geometry></visual></link>',
                f'  <joint name="{ACTUATOR_CHANNELS[i]}" type="prismatic"><parent link="leg{n}_cylinder"/>'
                f'<child link="leg{n}_rod"/><axis xyz="0 0 1"/>'
                f'<limit lower="{L.min_length:.6g}" upper="{L.max_length:.6g}" effort="0" velocity="1"/></joint>']
    return "\n".join(out + ["</robot>", ""])


def leg_angles(base_joints: np.ndarray, platform_joints_in_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(yaw (6,), pitch (6,)) turning a leg's z axis from b_i towards p_i: z' = Rz(yaw) Ry(pitch) z."""
    d = platform_joints_in_base - base_joints
    return np.arctan2(d[:, 1], d[:, 0]), np.arctan2(np.hypot(d[:, 0], d[:, 1]), d[:, 2])


def joint_positions(hexapod: Hexapod, lengths, initial=None) -> tuple[np.ndarray, np.ndarray]:
    """(positions in :func:`joint_names` order, the platform's datum pose about its home) of one sample of actuator
    lengths (6,); ``initial``: a datum pose to start the forward kinematics from (the last one)."""
    datum = Datum.of(hexapod)
    pose = forward_kinematics(datum, np.asarray(lengths, dtype=float)[None], initial=initial)[0]
    T = datum.platform_pose_in_base(pose[None])[0]
    x = matrix_to_pose(T)  # x y z roll pitch yaw
    p = hexapod.platform_joints @ T[:3, :3].T + T[:3, 3]
    yaw, pitch = leg_angles(hexapod.base_joints, p)
    legs = np.stack([yaw, pitch], axis=1).ravel()
    return np.concatenate([x[:3], x[[5, 4, 3]], legs, np.linalg.norm(p - hexapod.base_joints, axis=1)]), pose
