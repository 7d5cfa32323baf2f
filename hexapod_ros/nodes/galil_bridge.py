"""The Galil bridge node: the planner's joint-space trajectories to the DMC-4080, actuator feedback back.

    ros2 run hexapod_ros galil_bridge --ros-args -p host:=192.168.1.10 -p setup_file:=setup.yaml
    ros2 run hexapod_ros galil_bridge --ros-args -p fake:=true        # a fake controller in this process

A thin shell around :class:`hexapod_ros.app.bridge.executor.BridgeExecutor` (all the logic, without ROS): every
``/hexapod/actuator_trajectory`` is checked again against this node's own config and set-up
(:mod:`hexapod_ros.app.bridge.gate`), resampled onto the contour segments, pre-loaded and released when its sample 0
(the header stamp) is due. Publishes ``~/status`` (JSON: ``refused``, ``triggered``, ``done``, ``aborted``,
``stopped``, ``rearmed``, ``error``), ``/hexapod/actuator_feedback`` and ``/joint_states`` (polled with the limit
switches on a second link, which also keeps up the controller's host heartbeat), ``/diagnostics`` (``galil_bridge``),
``/hexapod/measured_pose`` and ``/hexapod/trigger_edge`` from the controller's data record
(:mod:`hexapod_ros.app.bridge.measured_motion`), and with ``fake`` the fake rig's ``/fake/actuator_truth`` and
``/fake/trigger_line``. Services (std_srvs/Trigger): ``~/stop`` (latches STOPPED), ``~/rearm``, ``~/home``,
``~/reconnect``.
"""
from __future__ import annotations

import gc
import json
import sys
from functools import partial

from hexapod_msgs.msg import ActuatorTrajectory, ExperimentEvent, SampleBlock, TriggerEdge
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Header, String
from std_srvs.srv import Trigger

from hexapod_ros.app.bridge import Request
from hexapod_ros.app.bridge.executor import BridgeExecutor, BridgeSetupError, validate_parameters
from hexapod_ros.contract import (ACTUATOR_CHANNELS, ACTUATOR_TRAJECTORY_TOPIC, ACTUATOR_UNITS, BRIDGE_STATUS_TOPIC,
                                  EVENT_TOPIC, FEEDBACK_TOPIC, JOINT_STATES_TOPIC, MEASURED_POSE_TOPIC,
                                  PLANNER_HEARTBEAT_TOPIC, SETPOINT_CHANNELS, SETPOINT_FRAME, SETPOINT_UNITS,
                                  TRIGGER_EDGE_TOPIC, TRUTH_TOPIC, relative)
from hexapod_ros.hardware.galil import QUEUE_AHEAD_S
from hexapod_ros.hardware.galil_protection import HEARTBEAT_TIMEOUT_S
from hexapod_ros.hardware.galil_record import DR_MAX, DR_MIN
from hexapod_ros.hardware.realtime import make_realtime
from hexapod_ros.nodes.common import (Diagnostics, ParameterError, declare_parameters, make_sample_block, qos,
                                      run_node, stamp_at)
from hexapod_ros.nodes.fake_rig import FakeTriggerLine, FakeTruth

__all__ = ["GalilBridgeNode", "main", "FEEDBACK_TOPIC", "TRUTH_TOPIC"]

PARAMETERS = {
    "host": ("127.0.0.1", "controller address"),
    "port": (23, "controller TCP port"),
    "fake": (False, "start a fake DMC-4080 in this process on an ephemeral port (host/port ignored; tests: "
                    "hexapod-run --fake runs it in its own process, nodes/fake_galil.py)"),
    "fake_motion_delay_s": (0.0411, "fake only: s between the trigger and the start of motion"),
    "fake_homed": (False, "fake only: the fake starts as if homed before (tests); else call ~/home"),
    "hexapod_config": ("", "hexapod YAML ('' = config/hexapod.yaml): the limits this node checks itself"),
    "setup_file": ("", "set-up YAML (payload for the thrust check); '' = no payload; give the planner's"),
    "use_clearance": (True, "check the yoke clearance (table cached on disk; first build ~30 s)"),
    "segment_ms": (2.0, "contour segment, ms (2**n servo samples)"),
    "trigger_output": (1, "digital output raised at the first segment (0 = none)"),
    "max_position_error_m": (0.005, "following error that stops the motion, m"),
    "late_tolerance_s": (0.05, "a trajectory checked later than this after its sample 0 was due is refused"),
    "max_lead_s": (60.0, "a trajectory whose sample 0 is due further ahead than this is refused"),
    "max_queue": (4, "trajectories waiting behind the running one; more are refused"),
    "max_duration_s": (1800.0, "longest trajectory accepted, s (bounds a message's size)"),
    "max_sample_rate_hz": (2000.0, "highest trajectory sample rate accepted"),
    "feedback_rate_hz": (50.0, "actuator feedback polling and host heartbeat rate"),
    "heartbeat_timeout_s": (HEARTBEAT_TIMEOUT_S, "host silence after which the controller's program stops the axes "
                                                 "while streaming, s (0 = the default, HEARTBEAT_TIMEOUT_S)"),
    "queue_ahead_s": (QUEUE_AHEAD_S, "least motion queued on the controller, s; at most 9 mm of actuator travel or "
                                     "0.5 s is queued (hardware.galil.QUEUE_AHEAD_M): what a dead host leaves"),
    "planner_timeout_s": (5.0, f"latch ERROR and stop a running motion when the planner's {PLANNER_HEARTBEAT_TOPIC}, "
                               "once seen, goes silent this long (0 = never)"),
    "diagnostics_period_s": (1.0, "s"),
    "measured_pose": (True, f"publish {MEASURED_POSE_TOPIC} from the controller's data record (DR over UDP) and a "
                            f"{TRIGGER_EDGE_TOPIC} per release"),
    "record_period_samples": (2, f"servo samples between data records (DR n, {DR_MIN} to {DR_MAX})"),
    "thread_switch_interval_s": (0.0005, "Python thread switch interval for this process (sys.setswitchinterval): "
                                         "how soon the streaming thread sees a lost link or a stop"),
    "realtime_priority": (20, "SCHED_FIFO priority of the streaming thread (0 = the default policy; needs root or "
                              "CAP_SYS_NICE): its wake-ups must beat the heartbeat timeout on a loaded host"),
}


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class GalilBridgeNode(Node):
    """The ROS shell of :class:`~hexapod_ros.app.bridge.executor.BridgeExecutor` (``self.ex``); ``hexapod``,
    ``fake``, ``client`` and ``bridge`` (the :class:`~hexapod_ros.app.bridge.GalilBridge`) are the executor's."""

    def __init__(self, own_process: bool = False, **kwargs):
        super().__init__("galil_bridge", **kwargs)
        p = self.p = declare_parameters(self, PARAMETERS)
        # in a process of its own every thread started from here on (executor, worker) is real-time; beside other
        # nodes only the streaming thread is (Worker)
        rt = make_realtime(p["realtime_priority"]) if own_process else None
        if rt:
            self.get_logger().warning(f"not real-time: {rt}")
        try:
            validate_parameters(p)
            # The streaming thread must get the interpreter within a fraction of a 2 ms segment (restored on destroy).
            self._switch_interval = sys.getswitchinterval()
            sys.setswitchinterval(min(self._switch_interval, p["thread_switch_interval_s"]))
            self.ex = ex = BridgeExecutor(p, emit=self._publish_status, clock_ns=self._now_ns, log=self._log,
                                          publish_pose=self._publish_pose, publish_edge=self._publish_edge)
        except BridgeSetupError as exc:
            raise ParameterError(str(exc)) from exc
        self.hexapod, self.fake, self.client, self.bridge = ex.hexapod, ex.fake, ex.client, ex.bridge
        self._fb_index = 0
        work, timers, watch = ReentrantCallbackGroup(), MutuallyExclusiveCallbackGroup(), \
            MutuallyExclusiveCallbackGroup()
        self._status_pub = self.create_publisher(String, "~/status", qos(BRIDGE_STATUS_TOPIC))
        self._fb_pub = self.create_publisher(SampleBlock, relative(FEEDBACK_TOPIC), qos(FEEDBACK_TOPIC))
        self._js_pub = self.create_publisher(JointState, relative(JOINT_STATES_TOPIC), 10)
        self._diag = Diagnostics(self, "galil_bridge", "DMC-4080")
        self._pose_pub = self.create_publisher(SampleBlock, relative(MEASURED_POSE_TOPIC), qos(MEASURED_POSE_TOPIC))
        self._edge_pub = self.create_publisher(TriggerEdge, relative(TRIGGER_EDGE_TOPIC), qos(TRIGGER_EDGE_TOPIC))
        why = ex.start_feed()
        if why:  # the bridge works as before, without the measured motion
            self.get_logger().warning(f"no {MEASURED_POSE_TOPIC}: {why}")
        else:
            self.create_subscription(ExperimentEvent, relative(EVENT_TOPIC), self._on_event, qos(EVENT_TOPIC),
                                     callback_group=watch)
        self.create_subscription(ActuatorTrajectory, relative(ACTUATOR_TRAJECTORY_TOPIC), self._on_trajectory,
                                 qos(ACTUATOR_TRAJECTORY_TOPIC), callback_group=work)
        # the planner watchdog has its own group: a busy feedback poll must not make a live planner look stale
        self.create_subscription(Header, relative(PLANNER_HEARTBEAT_TOPIC), lambda _: ex.planner_heartbeat(),
                                 qos(PLANNER_HEARTBEAT_TOPIC), callback_group=watch)
        if p["planner_timeout_s"] > 0:
            self.create_timer(0.1, ex.watch_planner, callback_group=watch)
        for name in ("stop", "rearm", "home", "reconnect"):
            self.create_service(Trigger, f"~/{name}", self._service(getattr(self.bridge, name)), callback_group=work)
        self.create_timer(1.0 / p["feedback_rate_hz"], self._poll, callback_group=timers)
        self.create_timer(p["diagnostics_period_s"], lambda: self._diag.publish(*ex.diagnostics()),
                          callback_group=timers)
        if self.fake:
            self.truth = FakeTruth(self, self.fake, callback_group=timers)
            if p["trigger_output"]:
                self.trigger_line = FakeTriggerLine(self, self.fake, p["trigger_output"], callback_group=timers)
        # everything built so far lives as long as the node: out of the collector's way, so that a full collection
        # (its pause holds the interpreter) stays short while streaming
        gc.freeze()
        self.get_logger().info(ex.ready_text())

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _log(self, level: str, text: str) -> None:
        log = self.get_logger()  # one call site per severity (rclpy requires it)
        if level == "error":
            log.error(text)
        elif level == "warn":
            log.warning(text)
        else:
            log.info(text)

    def _publish_status(self, doc: dict) -> None:
        self._status_pub.publish(String(data=json.dumps(doc)))

    def _publish_pose(self, b) -> None:
        self._pose_pub.publish(make_sample_block(stamp_at(b.stamp_ns), SETPOINT_FRAME, b.sample_rate,
                                                 SETPOINT_CHANNELS, SETPOINT_UNITS, b.first_index, b.poses))

    def _publish_edge(self, m) -> None:
        msg = TriggerEdge(experiment_id=m.experiment_id, stream=m.stream, sample_index=m.sample_index,
                          fraction=m.fraction)
        msg.header.stamp = stamp_at(m.stamp_ns)
        self._edge_pub.publish(msg)

    def _on_event(self, msg: ExperimentEvent):
        if msg.kind == ExperimentEvent.TRIGGER:
            self.ex.trigger(msg.experiment_id, _ns(msg.header.stamp))

    def _on_trajectory(self, msg: ActuatorTrajectory):
        self.ex.submit(Request(msg.trajectory_id, list(msg.actuators), msg.lengths, float(msg.sample_rate),
                               _ns(msg.header.stamp), msg.limits_digest, msg.velocities, msg.header.frame_id,
                               self._now_ns()))

    @staticmethod
    def _service(action):
        def call(request, response):
            response.success, response.message = action()
            return response
        return call

    def _poll(self):
        L = self.ex.poll()
        if L is None:
            return
        now = self.get_clock().now()
        self._fb_pub.publish(make_sample_block(now.to_msg(), SETPOINT_FRAME, self.p["feedback_rate_hz"],
                                               ACTUATOR_CHANNELS, ACTUATOR_UNITS, self._fb_index, L[None, :]))
        self._fb_index += 1
        self._js_pub.publish(JointState(header=Header(stamp=now.to_msg()), name=list(ACTUATOR_CHANNELS),
                                        position=[float(v) for v in L]))

    def destroy_node(self):
        if hasattr(self, "ex"):
            self.ex.close()
        if hasattr(self, "_switch_interval"):
            sys.setswitchinterval(self._switch_interval)
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(partial(GalilBridgeNode, own_process=True), args, threads=3)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
