"""The Galil bridge node: the planner's joint-space trajectories to the DMC-4080, actuator feedback back.

    ros2 run hexapod_ros galil_bridge --ros-args -p host:=192.168.1.10 -p setup_file:=setup.yaml
    ros2 run hexapod_ros galil_bridge --ros-args -p fake:=true        # a fake controller in this process

A thin shell around :class:`hexapod_ros.app.bridge.GalilBridge` (all the logic, without ROS). Subscribes
``/hexapod/actuator_trajectory`` (ActuatorTrajectory, transient local): every trajectory, whoever published it, is
checked again here against this node's own hexapod config and set-up (forward kinematics of the lengths, then the
planner's whole constraint set with the same kernels, the limits digest, homed, size; :mod:`hexapod_ros.app.bridge.gate`),
decimated to the contour segments, pre-loaded and released when its sample 0 (the header stamp) is due.

Publishes ``~/status`` (std_msgs/String JSON: ``refused``, ``triggered``, ``done``, ``aborted`` with
``final_lengths``, ``stopped``, ``rearmed``, ``error`` with ``message``), ``/hexapod/actuator_feedback`` (SampleBlock
a1..a6, m, polled with the limit switches on a second link, which also keeps up the controller's host heartbeat),
``/joint_states``, ``/diagnostics`` (status ``galil_bridge``: ``state`` ready/busy/stopped/error/not_homed,
``worker_alive``, ``worker_age_s``, ``homed``, ...). Services (std_srvs/Trigger): ``~/stop`` (latches STOPPED),
``~/rearm``, ``~/home``, ``~/reconnect``. With ``fake: true`` also ``/fake/actuator_truth`` (never on hardware).

With ``measured_pose`` (default): ``/hexapod/measured_pose`` (SampleBlock x..yaw as ``/hexapod/setpoint``, frame
``base``) from the controller's data record every ``record_period_samples`` servo samples, stamped in controller
time, and per release a ``/hexapod/trigger_edge`` (stream ``/hexapod/measured_pose``, transient local) paired with
the nearest TRIGGER on ``/hexapod/experiment``; :mod:`hexapod_ros.app.bridge.measured_motion`. Diagnostics
``measured_records``, ``lost_records``, ``last_edge``. Without a data record the bridge works as before (said once).
"""
from __future__ import annotations

import gc
import json
import math
import sys
import time
from functools import partial

from diagnostic_msgs.msg import DiagnosticArray
from hexapod_msgs.msg import ActuatorTrajectory, ExperimentEvent, SampleBlock, TriggerEdge
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Header, String
from std_srvs.srv import Trigger

from hexapod_ros.app.bridge import GalilBridge, Gate, Request
from hexapod_ros.app.bridge.gate import ACTUATORS
from hexapod_ros.app.bridge.measured_motion import MeasuredMotionFeed
from hexapod_ros.io.config import ConfigError
from hexapod_ros.core.clearance import table_for_hexapod
from hexapod_ros.core.geometry import load_hexapod
from hexapod_ros.hardware.fake_galil import FakeGalil
from hexapod_ros.hardware.galil import QUEUE_AHEAD_S, GalilClient, GalilError
from hexapod_ros.hardware.galil_protection import HEARTBEAT_TIMEOUT_S, Protection
from hexapod_ros.hardware.galil_record import DR_MAX, DR_MIN
from hexapod_ros.hardware.realtime import make_realtime
from hexapod_ros.hardware.twin_source import TRUTH_TOPIC
from hexapod_ros.io.bags import (EVENT_TOPIC, MEASURED_POSE_TOPIC, SETPOINT_CHANNELS, SETPOINT_FRAME, SETPOINT_UNITS,
                                 TRIGGER_EDGE_TOPIC)
from hexapod_ros.io.setup import check_setup_matches, load_setup
from hexapod_ros.nodes.fake_rig import FakeTriggerLine, FakeTruth
from hexapod_ros.nodes.common import (ParameterError, declare_parameters,
                                      diagnostic_status, latched_qos,
                                      make_sample_block, run_node, stamp_at, stream_qos)

__all__ = ["GalilBridgeNode", "main", "FEEDBACK_TOPIC", "TRUTH_TOPIC"]

FEEDBACK_TOPIC = "/hexapod/actuator_feedback"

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
    "planner_timeout_s": (5.0, "latch ERROR and stop a running motion when the planner's /diagnostics, once seen, "
                               "go silent this long (0 = never)"),
    "diagnostics_period_s": (1.0, "s"),
    "measured_pose": (True, "publish /hexapod/measured_pose from the controller's data record (DR over UDP) and a "
                            "/hexapod/trigger_edge per release"),
    "record_period_samples": (2, f"servo samples between data records (DR n, {DR_MIN} to {DR_MAX})"),
    "thread_switch_interval_s": (0.0005, "Python thread switch interval for this process (sys.setswitchinterval): "
                                         "how soon the streaming thread sees a lost link or a stop"),
    "realtime_priority": (20, "SCHED_FIFO priority of the streaming thread (0 = the default policy; needs root or "
                              "CAP_SYS_NICE): its wake-ups must beat the heartbeat timeout on a loaded host"),
}
POSITIVE = ("segment_ms", "queue_ahead_s", "max_position_error_m", "late_tolerance_s", "max_lead_s", "max_duration_s",
            "max_sample_rate_hz", "feedback_rate_hz", "diagnostics_period_s", "thread_switch_interval_s")


class GalilBridgeNode(Node):
    def __init__(self, own_process: bool = False, **kwargs):
        super().__init__("galil_bridge", **kwargs)
        p = self.p = declare_parameters(self, PARAMETERS)
        # in a process of its own every thread started from here on (executor, worker) is real-time; beside other
        # nodes only the streaming thread is (Worker)
        rt = make_realtime(p["realtime_priority"]) if own_process else None
        if rt:
            self.get_logger().warning(f"not real-time: {rt}")
        for name in POSITIVE:
            if not (math.isfinite(p[name]) and p[name] > 0):
                raise ParameterError(f"parameter '{name}': expected a finite number > 0, got {p[name]!r}")
        for name in ("max_queue", "planner_timeout_s", "heartbeat_timeout_s"):
            if not (math.isfinite(p[name]) and p[name] >= 0):
                raise ParameterError(f"parameter '{name}': expected a finite number >= 0, got {p[name]!r}")
        # The streaming thread must get the interpreter within a fraction of a 2 ms segment (restored on destroy).
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch_interval, p["thread_switch_interval_s"]))
        self.fake = self.client = self.poller = self.bridge = self.feed = None
        if not DR_MIN <= p["record_period_samples"] <= DR_MAX:
            raise ParameterError(f"parameter 'record_period_samples': expected {DR_MIN} to {DR_MAX} servo samples, "
                                 f"got {p['record_period_samples']!r}")
        datum = (0.0,) * 6
        try:
            self.hexapod = load_hexapod(p["hexapod_config"] or None)
            payload = None
            if p["setup_file"]:
                setup = load_setup(p["setup_file"])
                check_setup_matches(setup, self.hexapod, p["setup_file"])
                payload, datum = setup.payload, setup.motion_datum_in_platform
        except (ConfigError, OSError) as exc:
            raise ParameterError(f"parameter 'hexapod_config' / 'setup_file': {exc}") from exc
        try:
            table = table_for_hexapod(self.hexapod, progress=False) if p["use_clearance"] else None
            if p["heartbeat_timeout_s"] > 0:
                Protection.of(self.hexapod, heartbeat_timeout_s=p["heartbeat_timeout_s"])
            gate = Gate(self.hexapod, payload=payload, clearance_table=table, segment_ms=p["segment_ms"],
                        max_duration_s=p["max_duration_s"], max_sample_rate=p["max_sample_rate_hz"])
            warm = gate.warm_up()
        except (OSError, ValueError) as exc:
            raise ParameterError(f"parameters 'use_clearance' / 'segment_ms' / 'heartbeat_timeout_s' / 'setup_file': "
                                 f"{exc}") from exc
        host, port = p["host"], p["port"]
        try:
            if p["fake"]:
                self.fake = FakeGalil(self.hexapod, motion_delay=p["fake_motion_delay_s"], homed=p["fake_homed"])
                host, port = "127.0.0.1", self.fake.start().port
            self.client = GalilClient(host, port, hexapod=self.hexapod).connect()
            self.poller = GalilClient(host, port, hexapod=self.hexapod).connect()
            self.client.servo_on()
            self.bridge = GalilBridge(
                self.client, self.poller, gate, emit=self._publish_status, clock_ns=self._now_ns, log=self._log,
                segment_ms=p["segment_ms"], trigger_output=p["trigger_output"] or None,
                max_position_error=p["max_position_error_m"], max_queue=p["max_queue"],
                late_tolerance_s=p["late_tolerance_s"], max_lead_s=p["max_lead_s"], queue_ahead_s=p["queue_ahead_s"],
                realtime_priority=p["realtime_priority"],
                protection=Protection.of(self.hexapod, heartbeat_timeout_s=p["heartbeat_timeout_s"])
                if p["heartbeat_timeout_s"] > 0 else None)
            self.bridge.start()
            if p["measured_pose"]:
                self.feed = MeasuredMotionFeed(
                    self.client, host, self.fake.data_record.udp_port if self.fake else port, datum,
                    p["record_period_samples"], p["trigger_output"] or None, self._now_ns, self._publish_pose,
                    self._publish_edge)
        except (GalilError, OSError) as exc:
            self._close_hardware()
            raise ParameterError(f"parameter 'host': the controller at {host}:{port} cannot be used: {exc}") from exc
        self._fb_index = 0
        self._planner_seen = None
        work, timers, watch = ReentrantCallbackGroup(), MutuallyExclusiveCallbackGroup(), \
            MutuallyExclusiveCallbackGroup()
        self._status_pub = self.create_publisher(String, "~/status", stream_qos(100))
        self._fb_pub = self.create_publisher(SampleBlock, FEEDBACK_TOPIC, stream_qos(1000))
        self._js_pub = self.create_publisher(JointState, "/joint_states", 10)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._pose_pub = self.create_publisher(SampleBlock, MEASURED_POSE_TOPIC, stream_qos(1000))
        self._edge_pub = self.create_publisher(TriggerEdge, TRIGGER_EDGE_TOPIC, stream_qos(100, transient_local=True))
        why = self.feed.start() if self.feed is not None else "parameter measured_pose is false"
        if why:  # the bridge works as before, without the measured motion
            self.feed = None
            self.get_logger().warning(f"no {MEASURED_POSE_TOPIC}: {why}")
        else:
            self.create_subscription(ExperimentEvent, EVENT_TOPIC, self._on_event, stream_qos(100),
                                     callback_group=watch)
        self.create_subscription(ActuatorTrajectory, "/hexapod/actuator_trajectory", self._on_trajectory,
                                 latched_qos(), callback_group=work)
        # the planner watchdog has its own group: a busy feedback poll must not make a live planner look stale
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10, callback_group=watch)
        if p["planner_timeout_s"] > 0:
            self.create_timer(0.1, self._watch_planner, callback_group=watch)
        for name in ("stop", "rearm", "home", "reconnect"):
            self.create_service(Trigger, f"~/{name}", self._service(getattr(self.bridge, name)), callback_group=work)
        self.create_timer(1.0 / p["feedback_rate_hz"], self._poll, callback_group=timers)
        self.create_timer(p["diagnostics_period_s"], self._diagnostics, callback_group=timers)
        if self.fake:
            self.truth = FakeTruth(self, self.fake, callback_group=timers)
            if p["trigger_output"]:
                self.trigger_line = FakeTriggerLine(self, self.fake, p["trigger_output"], callback_group=timers)
        # everything built so far lives as long as the node: out of the collector's way, so that a full collection
        # (its pause holds the interpreter) stays short while streaming
        gc.freeze()
        self.get_logger().info(
            f"ready: controller {self.client.identity!r} at {host}:{port}{' (fake)' if self.fake else ''}, segments "
            f"{p['segment_ms']:g} ms, limits {gate.digest[:12]}, clearance {'on' if table is not None else 'OFF'}, "
            f"payload {payload.mass if payload else 0:g} kg, check warmed up in {warm:.2f} s, homed "
            f"{self.bridge.state.homed}, protection {'installed' if self.bridge.protection is not None else 'NONE'}")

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
        if doc.get("event") == "triggered" and self.feed is not None:
            self.feed.release(doc["due_ns"])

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
            self.feed.trigger(msg.experiment_id, msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)

    def _on_trajectory(self, msg: ActuatorTrajectory):
        self.bridge.submit(Request(msg.trajectory_id, list(msg.actuators), msg.lengths, float(msg.sample_rate),
                                   msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
                                   msg.limits_digest, msg.velocities, msg.header.frame_id, self._now_ns()))

    @staticmethod
    def _service(action):
        def call(request, response):
            response.success, response.message = action()
            return response
        return call

    def _on_diagnostics(self, msg: DiagnosticArray):
        if any(st.name == "planner" for st in msg.status):
            self._planner_seen = time.monotonic()

    def _watch_planner(self):
        seen, st = self._planner_seen, self.bridge.state
        if st.phase in ("preloading", "streaming") and seen is not None and \
                time.monotonic() - seen > self.p["planner_timeout_s"] and not st.latch:
            self.bridge.fault(f"the planner went silent (no /diagnostics for {time.monotonic() - seen:.1f} s): "
                              "motion stopped")

    def _poll(self):
        L = self.bridge.poll()
        if L is None:
            return
        now = self.get_clock().now()
        self._fb_pub.publish(make_sample_block(now.to_msg(), "base", self.p["feedback_rate_hz"], ACTUATORS,
                                               ["m"] * 6, self._fb_index, L[None, :]))
        self._fb_index += 1
        self._js_pub.publish(JointState(header=Header(stamp=now.to_msg()), name=list(ACTUATORS),
                                        position=[float(v) for v in L]))

    def _diagnostics(self):
        level, message, values = self.bridge.diagnostics()
        if self.feed is not None:
            for eid in self.feed.expire(self._now_ns()):
                self.get_logger().warning(f"experiment {eid!r}: no trigger edge in the data record within 0.5 s")
            values.update(self.feed.diagnostics())
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [diagnostic_status("galil_bridge", "DMC-4080", level, message, values)]
        self._diag_pub.publish(arr)

    def _close_hardware(self):
        if self.feed is not None:
            self.feed.stop()
        if self.bridge is not None:
            self.bridge.close()
        for c in (self.client, self.poller):
            if c is not None:
                try:
                    c.close()
                except Exception:  # noqa: BLE001 - closing on the way out
                    pass
        if self.fake is not None:
            self.fake.close()

    def destroy_node(self):
        self._close_hardware()
        if hasattr(self, "_switch_interval"):
            sys.setswitchinterval(self._switch_interval)
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(partial(GalilBridgeNode, own_process=True), args, threads=3)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
