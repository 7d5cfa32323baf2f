"""Smoke test of the hexapod_msgs interfaces built by scripts/bootstrap.sh from msg_defs/.

Checks the data-contract fields and types (CONTRACT.md) and a real publish/subscribe round trip through rclpy and
Fast DDS in one process.
"""
import math
import os
import time

# DDS stays on this machine even when this file is run without scripts/env.sh.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import pytest  # noqa: E402

import rclpy  # noqa: E402

from hexapod_msgs.msg import ActuatorTrajectory, ExperimentEvent, SampleBlock  # noqa: E402
from hexapod_msgs.srv import PlanMotion  # noqa: E402

SAMPLE_BLOCK_FIELDS = {
    "header": "std_msgs/Header",
    "sample_rate": "double",
    "channels": "sequence<string>",
    "units": "sequence<string>",
    "first_index": "uint64",
    "data": "sequence<double>",
}

EXPERIMENT_EVENT_FIELDS = {
    "header": "std_msgs/Header",
    "experiment_id": "string",
    "kind": "uint8",
    "design_json": "string",
}

ACTUATOR_TRAJECTORY_FIELDS = {
    "header": "std_msgs/Header",
    "trajectory_id": "string",
    "sample_rate": "double",
    "actuators": "sequence<string>",
    "lengths": "sequence<double>",
    "velocities": "sequence<double>",
    "limits_digest": "string",
    "first_sample": "uint32",
    "total_samples": "uint32",
}

PLAN_MOTION_REQUEST_FIELDS = {
    "mode": "uint8",
    "file": "string",
    "times": "sequence<double>",
    "poses": "sequence<double>",
    "duration_s": "double",
    "dry_run": "boolean",
}

PLAN_MOTION_RESPONSE_FIELDS = {
    "accepted": "boolean",
    "message": "string",
    "report_json": "string",
    "trajectory_id": "string",
    "duration_s": "double",
    "n_samples": "uint32",
}


@pytest.mark.parametrize(
    "cls, fields",
    [
        (SampleBlock, SAMPLE_BLOCK_FIELDS),
        (ExperimentEvent, EXPERIMENT_EVENT_FIELDS),
        (ActuatorTrajectory, ACTUATOR_TRAJECTORY_FIELDS),
        (PlanMotion.Request, PLAN_MOTION_REQUEST_FIELDS),
        (PlanMotion.Response, PLAN_MOTION_RESPONSE_FIELDS),
    ],
    ids=lambda v: getattr(v, "__name__", ""),
)
def test_fields_and_types(cls, fields):
    got = cls.get_fields_and_field_types()
    assert got == fields
    # field order is part of the wire format: keep the contract's order
    assert list(got) == list(fields)


def test_experiment_event_constants():
    assert (ExperimentEvent.START, ExperimentEvent.TRIGGER, ExperimentEvent.END, ExperimentEvent.ABORT) == (0, 1, 2, 3)
    e = ExperimentEvent(kind=ExperimentEvent.ABORT, experiment_id="e0")
    assert e.kind == 3 and e.design_json == ""


def test_plan_motion_constants():
    r = PlanMotion.Request
    assert (r.TARGET, r.SEQUENCE, r.TRAJECTORY, r.FILE) == (0, 1, 2, 3)
    req = PlanMotion.Request(mode=r.SEQUENCE, poses=[0.0] * 12, dry_run=True)
    assert req.mode == 1 and len(req.poses) == 12 and req.dry_run is True


def _sample_block():
    m = SampleBlock()
    m.header.stamp.sec = 1_700_000_000
    m.header.stamp.nanosec = 123_456_789
    m.header.frame_id = "load_cell"
    m.sample_rate = 1000.0
    m.channels = ["fx", "fy", "fz", "tx", "ty", "tz"]
    m.units = ["N", "N", "N", "N.m", "N.m", "N.m"]
    m.first_index = 2**40 + 7
    n = 500
    m.data = [math.sin(0.001 * k) * 10 ** (k % 7 - 3) for k in range(n * 6)] + [-0.0, 5e-324, 1.7976931348623157e308]
    return m


def test_publish_subscribe_round_trip(ros_domain):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy

    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=ros_domain.id)
    try:
        node = rclpy.create_node("test_msgs_round_trip_%d" % os.getpid(), context=ctx)
        topic = "/test_msgs/round_trip_%d" % os.getpid()
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
        received = []
        node.create_subscription(SampleBlock, topic, received.append, qos)
        pub = node.create_publisher(SampleBlock, topic, qos)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)

        sent = _sample_block()
        deadline = time.monotonic() + 10.0
        next_pub = 0.0
        while not received and time.monotonic() < deadline:
            now = time.monotonic()
            if now >= next_pub:  # publish again until discovery has matched the two ends
                pub.publish(sent)
                next_pub = now + 0.2
            executor.spin_once(timeout_sec=0.05)
        assert received, "no SampleBlock received within 10 s"

        got = received[0]
        assert got.header.stamp.sec == sent.header.stamp.sec
        assert got.header.stamp.nanosec == sent.header.stamp.nanosec
        assert got.header.frame_id == "load_cell"
        assert got.sample_rate == 1000.0
        assert list(got.channels) == list(sent.channels)
        assert list(got.units) == list(sent.units)
        assert got.first_index == 2**40 + 7
        assert len(got.data) == len(sent.data)
        assert [x.hex() for x in got.data] == [x.hex() for x in sent.data]  # bit-exact, -0.0 included
        assert got == sent
        executor.remove_node(node)
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
