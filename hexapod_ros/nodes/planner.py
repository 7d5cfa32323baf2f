"""The planner node: motion requests in, checked trajectories (or refusals) out.

A thin ROS 2 shell around :class:`hexapod_ros.app.plan_requests.PlanRequests` (the requests, the execution slot and
the recovery after the bridge refuses or aborts a plan) and :class:`hexapod_ros.app.planning.Planner` (the planning
and checking). Run it with ``planner`` (the console script) or ``ros2 run hexapod_ros planner`` on a ROS install.
An invalid parameter or configuration file is logged and raised from the constructor, which leaves no node behind.

Interfaces (docs/nodes.md): service ``~/plan`` (PlanMotion: TARGET, SEQUENCE, TRAJECTORY or FILE from the current
pose; refused while a plan runs, dry runs excepted); subscriptions ``~/trajectory`` (a whole sampled trajectory in
one SampleBlock, planned as a TRAJECTORY request), ``/galil_bridge/status`` and ``/hexapod/actuator_feedback``;
publishers ``~/report`` (the outcome of every request as JSON, see :mod:`hexapod_ros.app.plan_requests`),
``/hexapod/actuator_trajectory`` (each accepted plan, stamped with the time its sample 0 is due),
``/hexapod/setpoint`` (the motion-datum poses, ``block_size`` samples a block, each stamped when its first sample
is due) and ``/diagnostics`` (status ``planner``, hardware_id ``hexapod``).
"""
from __future__ import annotations

import sys

import numpy as np
from hexapod_msgs.msg import ActuatorTrajectory, SampleBlock
from hexapod_msgs.srv import PlanMotion
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from std_msgs.msg import Header, String

from hexapod_ros.app.plan_requests import MODE_NAMES, PlanRequests
from hexapod_ros.app.planning import MAX_SAMPLE_RATE_HZ, TRAJECTORY, PlannerConfigError, configure_planner
from hexapod_ros.app.trajectory_chunks import chunk_spans
from hexapod_ros.contract import (ACTUATOR_CHANNELS, ACTUATOR_TRAJECTORY_TOPIC, BRIDGE_STATUS_TOPIC,
                                  DIAGNOSTICS_TOPIC, FEEDBACK_TOPIC, PLANNER_HEARTBEAT_PERIOD_S,
                                  PLANNER_HEARTBEAT_TOPIC, SETPOINT_CHANNELS, SETPOINT_FRAME, SETPOINT_TOPIC,
                                  SETPOINT_UNITS, relative)
from hexapod_ros.io.config import ConfigError
from hexapod_ros.nodes.common import (Diagnostics, ParameterError, SampleBlockError, as_float64_array,
                                      declare_parameters, follow_period, make_sample_block, parse_sample_block, qos,
                                      run_node, stamp_at, stream_qos)

__all__ = ["PlannerNode", "main", "ACTUATOR_TRAJECTORY_TOPIC", "SETPOINT_TOPIC"]

PARAMETERS = {
    "hexapod_config": ("", "hexapod YAML file; '' = config/hexapod.yaml"),
    "setup_file": ("", "set-up YAML of the data contract (motion_datum_in_platform, payload); "
                       "'' = motion datum at the platform origin, no payload"),
    "sample_rate": (1000.0, "Hz, sample rate of the TARGET/SEQUENCE moves the planner builds (> 0)"),
    "block_size": (100, f"samples per SampleBlock on {SETPOINT_TOPIC} (>= 1)"),
    "start_delay_s": (0.5, "s, a plan's sample 0 is due this long after acceptance (>= 0)"),
    "pace_setpoints": (True, "publish each setpoint block when it falls due (false: all at once on acceptance)"),
    "use_clearance": (True, "check the U-joint yoke clearance (lookup table, cached on disk; first build ~30 s)"),
    "diagnostics_period_s": (1.0, f"s, period of the {DIAGNOSTICS_TOPIC} status (> 0)"),
}
RANGES = {"sample_rate": (0, MAX_SAMPLE_RATE_HZ, "Hz"), "block_size": (0, 1_000_000, "samples"),
          "start_delay_s": (0, 3600.0, "s", True), "diagnostics_period_s": (0, 3600.0, "s")}
#: settable at run time (the next plan's sample 0, the diagnostics' period); the rest is read-only
WRITABLE = ("start_delay_s", "diagnostics_period_s")


class PlannerNode(Node):
    """See the module docstring. ``kwargs`` go to :class:`rclpy.node.Node` (context, parameter_overrides, ...)."""

    def __init__(self, **kwargs):
        super().__init__("planner", **kwargs)
        try:
            self._configure()
        except (ConfigError, ValueError, OSError) as exc:
            self.get_logger().error(f"cannot start: {exc}")
            self.destroy_node()
            raise
        self.requests = PlanRequests(self.planner, clock=lambda: self.get_clock().now().nanoseconds,
                                     block_size=self.block_size, start_delay_s=self.start_delay_s,
                                     limits_digest=self.limits_digest)
        requests = MutuallyExclusiveCallbackGroup()  # planning, one request at a time
        timers = MutuallyExclusiveCallbackGroup()  # pacing and diagnostics go on while a request is planned
        self._report_pub = self.create_publisher(String, "~/report", stream_qos(100))
        self._traj_pub = self.create_publisher(ActuatorTrajectory, relative(ACTUATOR_TRAJECTORY_TOPIC),
                                               qos(ACTUATOR_TRAJECTORY_TOPIC))
        self._setpoint_pub = self.create_publisher(SampleBlock, relative(SETPOINT_TOPIC), qos(SETPOINT_TOPIC))
        self._diagnostics = Diagnostics(self, "planner", "hexapod")
        self._diag_pub = self._diagnostics._pub  # the tests wait for its subscriber
        self.create_service(PlanMotion, "~/plan", self._on_plan, callback_group=requests)
        self._trajectory_sub = self.create_subscription(SampleBlock, "~/trajectory", self._on_trajectory,
                                                        stream_qos(10), callback_group=requests)
        follow_period(self, self.create_timer(self.diagnostics_period_s, self._publish_diagnostics,
                                              callback_group=timers))
        self.add_post_set_parameters_callback(self._on_parameters)
        beat = self.create_publisher(Header, relative(PLANNER_HEARTBEAT_TOPIC), qos(PLANNER_HEARTBEAT_TOPIC))
        self.create_timer(PLANNER_HEARTBEAT_PERIOD_S,
                          lambda: beat.publish(Header(stamp=self.get_clock().now().to_msg())), callback_group=timers)
        # the bridge's outcome: a refused or aborted plan frees the slot and puts the current pose where the
        # platform is (the plan's start when it never moved, else the forward kinematics of the feedback)
        self.create_subscription(String, relative(BRIDGE_STATUS_TOPIC), self._on_bridge_status, qos(BRIDGE_STATUS_TOPIC),
                                 callback_group=requests)
        self.create_subscription(SampleBlock, relative(FEEDBACK_TOPIC), self._on_feedback, stream_qos(10),
                                 callback_group=timers)
        if self.pace_setpoints:
            period = max(0.001, min(0.01, 0.25 * self.block_size / self.planner.sample_rate))
            self.create_timer(period, self._publish_due_blocks, callback_group=timers)
        self.get_logger().info(
            f"ready: {self._hexapod_file}, {self._setup_desc}, {self.planner.sample_rate:g} Hz, "
            f"clearance {'on' if self.planner.table is not None else 'off'}, "
            f"setpoints {'paced' if self.pace_setpoints else 'unpaced'}, limits {self.limits_digest[:12]}")

    # ------------------------------------------------------------------------------------------------ set-up
    def _configure(self):
        p = declare_parameters(self, PARAMETERS, RANGES, WRITABLE)
        try:
            self.planner, self._setup_desc = configure_planner(p, log=self.get_logger().info,
                                                               debug=self.get_logger().debug)
        except PlannerConfigError as exc:
            raise ParameterError(str(exc)) from exc
        self._hexapod_file = p["hexapod_config"] or "config/hexapod.yaml"
        self.block_size = int(p["block_size"])
        self.start_delay_s = float(p["start_delay_s"])
        self.pace_setpoints = bool(p["pace_setpoints"])
        self.diagnostics_period_s = float(p["diagnostics_period_s"])
        self.limits_digest = self.planner.hexapod.digest()

    def _on_parameters(self, params):
        for prm in params:
            if prm.name == "start_delay_s":
                self.start_delay_s = self.requests.start_delay_s = float(prm.value)

    # ---------------------------------------------------------------------------------------------- requests
    def _on_plan(self, request, response):
        out = self._handle("service", int(request.mode), poses=np.asarray(request.poses, dtype=float),
                           times=np.asarray(request.times, dtype=float), file=request.file,
                           duration_s=float(request.duration_s), dry_run=bool(request.dry_run))
        for key in ("accepted", "message", "report_json", "trajectory_id", "duration_s", "n_samples"):
            setattr(response, key, out[key])
        return response

    def _on_trajectory(self, msg: SampleBlock):
        try:
            P = parse_sample_block(msg, SETPOINT_CHANNELS, SETPOINT_UNITS, frame_ids=(SETPOINT_FRAME, ""))
        except SampleBlockError as exc:
            self._handle("topic", TRAJECTORY, error=f"bad trajectory message: {exc}")
            return
        self._handle("topic", TRAJECTORY, poses=P, times=np.arange(P.shape[0]) / float(msg.sample_rate))

    def _handle(self, source, mode, **request) -> dict:
        """Plan one request (or refuse it), publish what it calls for, report it; returns the outcome dict."""
        outcome = self.requests.handle(source, mode, **request)
        out, plan = outcome.out, outcome.plan
        if outcome.failure:
            self.get_logger().error(f"planner failed on a {MODE_NAMES.get(mode, mode)} request:\n{outcome.failure}")
        if outcome.executed:
            self._execute(outcome)
        self._report_pub.publish(String(data=outcome.report_text()))
        what = f"[{source} {out['mode']}{' dry run' if out['dry_run'] else ''}]"
        if out["accepted"]:
            when = (f", sample 0 due in {self.start_delay_s:.3f} s, setpoint index {out['first_index']}"
                    if outcome.executed else " (nothing published)")
            self.get_logger().info(f"accepted {what} {plan.trajectory_id}: {out['n_samples']} samples, "
                                   f"{out['duration_s']:.3f} s{when}: {out['message']}")
        else:
            self.get_logger().warning(f"refused {what}: {out['message']}")
        return out

    # ------------------------------------------------------------------------------------------- publishing
    def _execute(self, outcome) -> None:
        """Publish an executed plan: the ActuatorTrajectory now, the setpoint blocks now or when due."""
        plan, rate = outcome.plan, outcome.out["sample_rate"]
        n = plan.lengths.shape[0]
        for a, k in chunk_spans(n, rate):  # about 1 MB a message (app/trajectory_chunks.py)
            traj = ActuatorTrajectory(trajectory_id=plan.trajectory_id, sample_rate=rate, first_sample=a,
                                      total_samples=n, actuators=list(ACTUATOR_CHANNELS),
                                      limits_digest=plan.report.limits_digest)
            traj.header.stamp, traj.header.frame_id = stamp_at(outcome.t0_ns), SETPOINT_FRAME
            traj.lengths = as_float64_array(plan.lengths[a:a + k])
            traj.velocities = as_float64_array(plan.velocities[a:a + k])
            self._traj_pub.publish(traj)
        blocks = [(b.due_ns, make_sample_block(stamp_at(b.due_ns), SETPOINT_FRAME, rate, SETPOINT_CHANNELS,
                                               SETPOINT_UNITS, b.first_index, b.poses)) for b in outcome.blocks]
        if self.pace_setpoints:
            self.requests.slot.queue(blocks)
        else:
            for _, msg in blocks:
                self._setpoint_pub.publish(msg)

    def _on_feedback(self, msg: SampleBlock):
        self.requests.slot.note_feedback(msg.channels, msg.data)

    def _on_bridge_status(self, msg: String):
        line = self.requests.bridge_status(msg.data)
        if line is not None:
            self.get_logger().warn(line)

    def _publish_due_blocks(self):
        for msg in self.requests.slot.pop_due(self.get_clock().now().nanoseconds):
            self._setpoint_pub.publish(msg)

    def _publish_diagnostics(self):
        self._diagnostics.publish(*self.requests.diagnostics(self.get_clock().now().nanoseconds))


def main(args=None) -> int:
    return run_node(PlannerNode, args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
