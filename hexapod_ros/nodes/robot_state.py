"""The robot_state node: the rig in standard types, for RViz, PlotJuggler and Foxglove without project code.

    ros2 run hexapod_ros robot_state --ros-args -p setup_file:=config/setup_dry_cylinder.yaml

Publishes the URDF of :mod:`hexapod_ros.app.robot_description` on ``/robot_description`` (std_msgs/String,
latched, as robot_state_publisher does), and, from the Galil bridge's ``/hexapod/actuator_feedback`` at
``rate_hz`` of its sample clock, ``/joint_states`` (the platform's six virtual joints, each leg's yaw, pitch and
length) and ``~/platform_pose`` (geometry_msgs/PoseStamped in ``base``, from the lengths by forward kinematics);
from ``/hexapod/setpoint``, ``~/setpoint_pose`` (the commanded platform in ``base``, through the set-up's home and
datum). A robot_state_publisher fed with ``/robot_description`` and ``/joint_states`` gives the TF tree. The work is
:class:`hexapod_ros.app.rig_view.RigView`.
"""
from __future__ import annotations

import sys

from geometry_msgs.msg import PoseStamped
from hexapod_msgs.msg import SampleBlock
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Header, String

from hexapod_ros.app.rig_view import RigView
from hexapod_ros.app.robot_description import joint_names, urdf
from hexapod_ros.contract import (ACTUATOR_CHANNELS, ACTUATOR_UNITS, FEEDBACK_TOPIC, JOINT_STATES_TOPIC,
                                  ROBOT_DESCRIPTION_TOPIC, SETPOINT_CHANNELS, SETPOINT_FRAME, SETPOINT_TOPIC,
                                  SETPOINT_UNITS, relative)
from hexapod_ros.core.tracking import quaternion_xyzw
from hexapod_ros.io.config import ConfigError
from hexapod_ros.io.hexapod_file import load_hexapod
from hexapod_ros.io.setup import load_setup
from hexapod_ros.nodes.common import (Diagnostics, ParameterError, SampleBlockError, declare_parameters,
                                      follow_period, parse_sample_block, qos, run_node, stamp_at)

__all__ = ["RobotStateNode", "main", "PARAMETERS"]

PARAMETERS = {
    "hexapod_config": ("", "hexapod YAML ('' = config/hexapod.yaml)"),
    "setup_file": ("", "the contract's set-up YAML, for ~/setpoint_pose ('' = the datum at the platform's origin)"),
    "rate_hz": (30.0, "views a second of each stream, by its sample clock"),
    "diagnostics_period_s": (1.0, "s"),
}
RANGES = {"rate_hz": (0, 1000.0, "Hz"), "diagnostics_period_s": (0, 3600.0, "s")}
#: settable at run time (``ros2 param set``); the rest is read-only
WRITABLE = ("diagnostics_period_s",)


def _pose_msg(stamp_ns: int, T) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp, msg.header.frame_id = stamp_at(stamp_ns), SETPOINT_FRAME
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in T[:3, 3])
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = quaternion_xyzw(T[:3, :3])
    return msg


class RobotStateNode(Node):
    def __init__(self, **kwargs):
        super().__init__("robot_state", **kwargs)
        p = declare_parameters(self, PARAMETERS, RANGES, WRITABLE)
        try:
            hexapod = load_hexapod(p["hexapod_config"] or None)
        except ConfigError as exc:
            raise ParameterError(f"parameter 'hexapod_config': {exc}") from None
        try:
            setup = load_setup(p["setup_file"]) if p["setup_file"] else None
        except (OSError, ValueError) as exc:
            raise ParameterError(f"parameter 'setup_file': {exc}") from None
        self.view = RigView(hexapod, p["rate_hz"], setup)
        self._names = joint_names()
        self._urdf_pub = self.create_publisher(String, relative(ROBOT_DESCRIPTION_TOPIC), qos(ROBOT_DESCRIPTION_TOPIC))
        self._urdf_pub.publish(String(data=urdf(hexapod)))
        self._js_pub = self.create_publisher(JointState, relative(JOINT_STATES_TOPIC), 10)
        self._pose_pub = self.create_publisher(PoseStamped, "~/platform_pose", 10)
        self._sp_pub = self.create_publisher(PoseStamped, "~/setpoint_pose", 10)
        self.create_subscription(SampleBlock, relative(FEEDBACK_TOPIC), self._on_feedback, qos(FEEDBACK_TOPIC))
        self.create_subscription(SampleBlock, relative(SETPOINT_TOPIC), self._on_setpoint, qos(SETPOINT_TOPIC))
        self._diagnostics = Diagnostics(self, "robot_state", "urdf")
        follow_period(self, self.create_timer(p["diagnostics_period_s"], self._publish_diagnostics))
        self.get_logger().info(f"ready: {ROBOT_DESCRIPTION_TOPIC} published, {len(self._names)} joints on "
                               f"{JOINT_STATES_TOPIC} at {p['rate_hz']:g} Hz")

    def _block(self, msg, channels, units):
        try:
            return parse_sample_block(msg, channels, units)
        except SampleBlockError as exc:
            self.view.stats["last_error"] = f"block ignored: {exc}"
            return None

    def _on_feedback(self, msg: SampleBlock):
        x = self._block(msg, ACTUATOR_CHANNELS, ACTUATOR_UNITS)
        got = None if x is None else self.view.on_feedback(_ns(msg.header.stamp), msg.sample_rate, x)
        if got is None:
            return
        stamp, q, T = got
        self._js_pub.publish(JointState(header=Header(stamp=stamp_at(stamp), frame_id=SETPOINT_FRAME), name=self._names, position=[float(v) for v in q]))
        self._pose_pub.publish(_pose_msg(stamp, T))

    def _on_setpoint(self, msg: SampleBlock):
        x = self._block(msg, SETPOINT_CHANNELS, SETPOINT_UNITS)
        got = None if x is None else self.view.on_setpoint(_ns(msg.header.stamp), msg.sample_rate, x)
        if got is not None:
            self._sp_pub.publish(_pose_msg(*got))

    def _publish_diagnostics(self):
        s = self.view.stats
        level = "WARN" if s["kinematics_failures"] else "OK"
        self._diagnostics.publish(level, s["last_error"] or "showing the rig", dict(s))


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def main(args=None) -> int:
    return run_node(RobotStateNode, args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
