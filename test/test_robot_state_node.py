"""The robot_state node on real DDS: a late joiner gets the latched URDF, and the actuator feedback comes out as
/joint_states and a PoseStamped at the node's rate of the feedback's sample clock."""
import time
import xml.etree.ElementTree as ET

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from hexapod_msgs.msg import SampleBlock
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from hexapod_ros.app.robot_description import joint_names
from hexapod_ros.contract import (ACTUATOR_CHANNELS, ACTUATOR_UNITS, FEEDBACK_TOPIC, JOINT_STATES_TOPIC,
                                  ROBOT_DESCRIPTION_TOPIC)
from hexapod_ros.core.kinematics import Datum, inverse_kinematics
from hexapod_ros.io.hexapod_file import load_hexapod
from hexapod_ros.nodes.common import make_sample_block, qos, stamp_at
from hexapod_ros.nodes.robot_state import RobotStateNode


def test_the_rig_in_standard_types(ros_domain):
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=ros_domain.id)
    try:
        node = RobotStateNode(context=ctx, parameter_overrides=[Parameter("rate_hz", value=10.0)])
        client = rclpy.create_node("robot_state_client", context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        ex.add_node(client)
        for _ in range(10):  # the URDF was published before anyone listened
            ex.spin_once(timeout_sec=0.05)
        urdf, joints, poses = [], [], []
        client.create_subscription(String, ROBOT_DESCRIPTION_TOPIC, urdf.append, qos(ROBOT_DESCRIPTION_TOPIC))
        client.create_subscription(JointState, JOINT_STATES_TOPIC, joints.append, 100)
        client.create_subscription(PoseStamped, "/robot_state/platform_pose", poses.append, 100)
        fb = client.create_publisher(SampleBlock, FEEDBACK_TOPIC, qos(FEEDBACK_TOPIC))
        deadline = time.monotonic() + 10
        while (not urdf or fb.get_subscription_count() < 1) and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        assert urdf and ET.fromstring(urdf[0].data).tag == "robot"
        hexapod = load_hexapod()
        home = inverse_kinematics(Datum.of(hexapod), np.zeros((1, 6)))[0]
        t0 = 1_767_225_600 * 1_000_000_000
        for k in range(20):  # 1 s of feedback at 1 kHz in 50 ms blocks, sent as fast as possible
            fb.publish(make_sample_block(stamp_at(t0 + k * 50_000_000), "base", 1000.0, ACTUATOR_CHANNELS,
                                         ACTUATOR_UNITS, 50 * k, np.tile(home, (50, 1))))
        deadline = time.monotonic() + 10
        while len(joints) < 10 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        for _ in range(10):
            ex.spin_once(timeout_sec=0.02)
        assert len(joints) == 10  # 10 Hz of the feedback's clock, however fast it came
        assert list(joints[0].name) == joint_names()
        np.testing.assert_allclose(joints[0].position[18:], home, atol=1e-9)
        assert len(poses) == 10 and poses[0].header.frame_id == "base"
        assert abs(poses[0].pose.position.z - hexapod.platform_home_z) < 1e-9
        node.destroy_node()
        client.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
