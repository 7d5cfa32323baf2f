"""The planner node: motion requests in, checked trajectories (or refusals) out.

A thin ROS 2 shell around :class:`hexapod_ros.app.planning.Planner`, which does all the planning and checking. Run it with
``planner`` (the console script) or ``ros2 run hexapod_ros planner`` on a ROS install.

Parameters (read-only, set at start):
    ``hexapod_config`` (string, '')       hexapod YAML; '' = config/hexapod.yaml
    ``setup_file`` (string, '')           the contract's set-up YAML (motion_datum_in_platform, payload);
                                          '' = motion datum at the platform origin, no payload
    ``sample_rate`` (double, 1000.0)      Hz, of the TARGET / SEQUENCE moves the planner builds
    ``block_size`` (integer, 100)         samples per SampleBlock on /hexapod/setpoint
    ``start_delay_s`` (double, 0.5)       a plan's sample 0 is due this long after its acceptance
    ``pace_setpoints`` (bool, true)       true: publish each setpoint block when its first sample is due;
                                          false: publish all blocks at once right after acceptance (tests, offline)
    ``use_clearance`` (bool, true)        check the yoke clearance (table cached on disk; first build ~30 s)
    ``diagnostics_period_s`` (double, 1.0)
An invalid parameter or configuration file is logged and raised from the constructor, which leaves no node behind.

Interfaces:
    service ``~/plan`` (hexapod_msgs/srv/PlanMotion): plan a TARGET, SEQUENCE, TRAJECTORY or FILE request from
        the current pose (where the last accepted plan ends; home at start). Refused while an accepted plan is still
        running (until its last sample is due), except for dry runs. When the bridge reports the running plan
        ``refused`` or ``aborted`` on ``/galil_bridge/status``, the slot is freed, its remaining setpoints are
        dropped, and the current pose becomes the plan's start (refused) or the forward kinematics of the lengths
        the bridge read at rest after the stop (aborted; else of the last ``/hexapod/actuator_feedback``). ``dry_run`` checks only: nothing is published
        but the report and the current pose does not move.
    subscription ``~/trajectory`` (hexapod_msgs/msg/SampleBlock): a whole sampled trajectory in one message,
        channels ``x y z roll pitch yaw`` (any order), units ``m m m rad rad rad``, frame_id ``base`` or empty,
        sample i at i / sample_rate; planned like a TRAJECTORY request (header.stamp and first_index are ignored).
    publisher ``~/report`` (std_msgs/String): the outcome of every request, service or topic, as JSON (below).
    publisher ``/hexapod/actuator_trajectory`` (hexapod_msgs/msg/ActuatorTrajectory; reliable, transient local,
        depth 1): each accepted plan, stamped with the time its sample 0 is due, lengths and velocities N x 6.
    publisher ``/hexapod/setpoint`` (hexapod_msgs/msg/SampleBlock; reliable, depth 1000): the accepted plans'
        motion-datum poses as in CONTRACT.md, ``block_size`` samples a block, each block stamped with the time its
        first sample is due; ``first_index`` counts samples since this node's stream started, across plans.
    publisher ``/diagnostics`` (diagnostic_msgs/DiagnosticArray): every ``diagnostics_period_s``, one status
        ``planner`` (hardware_id ``hexapod``): OK, or WARN when the last request was refused (until the next
        acceptance, dry runs included); keys plans_accepted (executed plans), plans_refused, dry_runs_accepted,
        busy, current_pose (where the last accepted plan ends, JSON list), last_message, last_trajectory_id,
        limits_digest, next_setpoint_index, pending_setpoint_blocks, clearance (on/off).

JSON on ``~/report`` (one object per request)::

    {"source": "service" | "topic",           # where the request came from
     "mode": "TARGET" | "SEQUENCE" | "TRAJECTORY" | "FILE" | "<number>",
     "dry_run": false,
     "accepted": true,
     "message": "safe: all 12 constraints pass over 114 samples",   # the one line for the operator
     "trajectory_id": "3f2a...",              # "" when refused
     "n_samples": 114, "duration_s": 0.113, "sample_rate": 1000.0,   # 0 when refused
     "start_time_s": 1712345678.5,            # node-clock time sample 0 is due; null unless executed
     "first_index": 228,                      # setpoint index of sample 0; null unless executed
     "limits_digest": "ab12...",              # sha256 of the hexapod configuration the planner checks against
     "report": {...} | null}                  # SafetyReport.to_dict() (as in report_json), null if not checked

The PlanMotion response carries the same accepted, message, trajectory_id, duration_s, n_samples, and report_json =
the SafetyReport JSON alone ("" when there is none).
"""
from __future__ import annotations

import json
import math
import sys
import threading
import time
import traceback
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from hexapod_msgs.msg import ActuatorTrajectory, SampleBlock
from hexapod_msgs.srv import PlanMotion
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from std_msgs.msg import String

from hexapod_ros.io.config import ConfigError
from hexapod_ros.core.clearance import table_for_hexapod
from hexapod_ros.core.geometry import load_hexapod
from hexapod_ros.core.kinematics import KinematicsError, forward_kinematics
from hexapod_ros.io.setup import check_setup_matches, load_setup
from hexapod_ros.nodes.common import (POSE_CHANNELS, POSE_UNITS, ParameterError, SampleBlockError,
                                      as_float64_array, declare_parameters, diagnostic_status, latched_qos,
                                      make_sample_block, parse_sample_block, run_node, stamp_at, stream_qos)
from hexapod_ros.app.planning import FILE, SEQUENCE, TARGET, TRAJECTORY, Planner

__all__ = ["PlannerNode", "main", "ACTUATOR_TRAJECTORY_TOPIC", "SETPOINT_TOPIC"]

ACTUATOR_TRAJECTORY_TOPIC = "/hexapod/actuator_trajectory"
SETPOINT_TOPIC = "/hexapod/setpoint"
BRIDGE_STATUS_TOPIC = "/galil_bridge/status"
FEEDBACK_TOPIC = "/hexapod/actuator_feedback"
ACTUATORS = ("a1", "a2", "a3", "a4", "a5", "a6")
MODE_NAMES = {TARGET: "TARGET", SEQUENCE: "SEQUENCE", TRAJECTORY: "TRAJECTORY", FILE: "FILE"}

#: Fastest sample rate planned: the bridge's ``max_sample_rate`` (hexapod_ros/app/bridge/gate.py, 2000 Hz).
MAX_SAMPLE_RATE_HZ = 2000.0

PARAMETERS = {
    "hexapod_config": ("", "hexapod YAML file; '' = config/hexapod.yaml"),
    "setup_file": ("", "set-up YAML of the data contract (motion_datum_in_platform, payload); "
                       "'' = motion datum at the platform origin, no payload"),
    "sample_rate": (1000.0, "Hz, sample rate of the TARGET/SEQUENCE moves the planner builds (> 0)"),
    "block_size": (100, "samples per SampleBlock on /hexapod/setpoint (>= 1)"),
    "start_delay_s": (0.5, "s, a plan's sample 0 is due this long after acceptance (>= 0)"),
    "pace_setpoints": (True, "publish each setpoint block when it falls due (false: all at once on acceptance)"),
    "use_clearance": (True, "check the U-joint yoke clearance (lookup table, cached on disk; first build ~30 s)"),
    "diagnostics_period_s": (1.0, "s, period of the /diagnostics status (> 0)"),
}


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
        self._lock = threading.Lock()
        self._busy_until_ns = 0  # node-clock time the last sample of the running plan is due
        self._next_index = 0  # first_index of the next setpoint sample
        self._pending: deque = deque()  # (due_ns, SampleBlock) waiting for the pacing timer
        self._accepted = self._refused = self._dry_runs = 0
        self._warn = False
        self._last_message = "no request yet"
        self._last_id = ""
        self._start_pose: dict = {}  # trajectory_id -> the pose its plan started from
        self._feedback = None  # the bridge's last actuator lengths (6,)

        requests = MutuallyExclusiveCallbackGroup()  # planning, one request at a time
        timers = MutuallyExclusiveCallbackGroup()  # pacing and diagnostics go on while a request is planned
        self._report_pub = self.create_publisher(String, "~/report", stream_qos(100))
        self._traj_pub = self.create_publisher(ActuatorTrajectory, ACTUATOR_TRAJECTORY_TOPIC, latched_qos())
        self._setpoint_pub = self.create_publisher(SampleBlock, SETPOINT_TOPIC, stream_qos(1000))
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_service(PlanMotion, "~/plan", self._on_plan, callback_group=requests)
        self._trajectory_sub = self.create_subscription(SampleBlock, "~/trajectory", self._on_trajectory,
                                                        stream_qos(10), callback_group=requests)
        self.create_timer(self.diagnostics_period_s, self._publish_diagnostics, callback_group=timers)
        # the bridge's outcome: a refused or aborted plan frees the slot and puts the current pose where the
        # platform is (the plan's start when it never moved, else the forward kinematics of the feedback)
        self.create_subscription(String, BRIDGE_STATUS_TOPIC, self._on_bridge_status, stream_qos(100),
                                 callback_group=requests)
        self.create_subscription(SampleBlock, FEEDBACK_TOPIC, self._on_feedback, stream_qos(10),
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
        p = declare_parameters(self, PARAMETERS)
        rate = p["sample_rate"]
        if not (math.isfinite(rate) and rate > 0):
            raise ParameterError(f"parameter 'sample_rate': expected a finite number of Hz > 0, got {rate!r}")
        if rate > MAX_SAMPLE_RATE_HZ:
            raise ParameterError(f"parameter 'sample_rate': expected at most {MAX_SAMPLE_RATE_HZ:g} Hz (the bridge "
                                 f"refuses faster trajectories), got {rate:g}")
        for name in ("start_delay_s", "diagnostics_period_s"):
            v = p[name]
            ok = math.isfinite(v) and (v >= 0 if name == "start_delay_s" else v > 0) and v <= 3600.0
            if not ok:
                raise ParameterError(f"parameter '{name}': expected a finite number of seconds "
                                     f"{'>= 0' if name == 'start_delay_s' else '> 0'} and at most 3600, got {v!r}")
        try:
            hexapod = load_hexapod(p["hexapod_config"] or None)
        except (ConfigError, OSError) as exc:
            raise ParameterError(f"parameter 'hexapod_config': {exc}") from exc
        if rate < hexapod.min_sample_rate:
            raise ParameterError(f"parameter 'sample_rate': {rate:g} Hz is below the controller's minimum "
                                 f"{hexapod.min_sample_rate:g} Hz (hexapod.trajectory.min_sample_rate)")
        if not 1 <= p["block_size"] <= rate:
            raise ParameterError(f"parameter 'block_size': expected a whole number from 1 to {rate:g} (one second "
                                 f"of samples), got {p['block_size']}")
        datum, payload = (0.0,) * 6, None
        self._setup_desc = "datum at the platform origin, no payload"
        if p["setup_file"]:
            try:
                setup = load_setup(p["setup_file"])
                check_setup_matches(setup, hexapod, p["setup_file"])
            except (ConfigError, OSError) as exc:
                raise ParameterError(f"parameter 'setup_file': {exc}") from exc
            datum, payload = tuple(float(v) for v in setup.motion_datum_in_platform), setup.payload
            self._setup_desc = f"set-up {p['setup_file']} (payload {payload.mass:g} kg)"
        table = None
        if p["use_clearance"]:
            self.get_logger().info("loading the yoke clearance table (built and cached on first use, ~30 s)")
            try:
                table = table_for_hexapod(hexapod, progress=False)
            except (OSError, ValueError) as exc:
                raise ParameterError(f"parameter 'use_clearance': cannot load or build the table: {exc}") from exc
        self.planner = Planner(hexapod, datum_in_platform=datum, payload=payload, clearance_table=table,
                               sample_rate=rate)
        # Warm up: the first check compiles (or loads) the checker's kernels, which can take seconds; do it now
        # rather than in the first request. A hold at home, not committed: the planner's pose stays home.
        t0 = time.monotonic()
        warm = self.planner.plan(TARGET, poses=np.zeros(6), commit=False)
        if not warm.accepted:
            raise ParameterError(f"parameters 'hexapod_config' / 'setup_file': even a hold at home fails the "
                                 f"check with {self._setup_desc}: {warm.message}")
        self.get_logger().debug(f"planner warmed up in {time.monotonic() - t0:.2f} s")
        self._hexapod_file = p["hexapod_config"] or "config/hexapod.yaml"
        self.block_size = int(p["block_size"])
        self.start_delay_s = float(p["start_delay_s"])
        self.pace_setpoints = bool(p["pace_setpoints"])
        self.diagnostics_period_s = float(p["diagnostics_period_s"])
        self.limits_digest = hexapod.digest()

    # ---------------------------------------------------------------------------------------------- requests
    def _on_plan(self, request, response):
        out = self._handle("service", int(request.mode), poses=np.asarray(request.poses, dtype=float),
                           times=np.asarray(request.times, dtype=float), file=request.file,
                           duration_s=float(request.duration_s), dry_run=bool(request.dry_run))
        response.accepted = out["accepted"]
        response.message = out["message"]
        response.report_json = out["report_json"]
        response.trajectory_id = out["trajectory_id"]
        response.duration_s = out["duration_s"]
        response.n_samples = out["n_samples"]
        return response

    def _on_trajectory(self, msg: SampleBlock):
        try:
            P = parse_sample_block(msg, POSE_CHANNELS, POSE_UNITS, frame_ids=("base", ""))
        except SampleBlockError as exc:
            self._handle("topic", TRAJECTORY, error=f"bad trajectory message: {exc}")
            return
        self._handle("topic", TRAJECTORY, poses=P, times=np.arange(P.shape[0]) / float(msg.sample_rate))

    def _handle(self, source, mode, *, poses=(), times=(), file="", duration_s=0.0, dry_run=False, error=None):
        """Plan one request (or refuse it), publish what it calls for, report it; returns the outcome dict."""
        now_ns = self.get_clock().now().nanoseconds
        plan = None
        with self._lock:
            busy_ns = self._busy_until_ns - now_ns
            busy = busy_ns > 0 or bool(self._pending)
        if error is None and not dry_run and busy:
            error = (f"busy: trajectory {self._last_id} runs for another {max(busy_ns, 0) * 1e-9:.3f} s; "
                     "send again after it ends (dry_run checks are allowed meanwhile)")
        if error is None and not (math.isfinite(duration_s) and duration_s >= 0):
            error = f"bad request: duration_s: expected a finite number >= 0 (0 = shortest), got {duration_s!r}"
        if error is None:
            try:
                plan = self.planner.plan(mode, poses=poses, times=times, file=file, duration_s=duration_s,
                                         commit=not dry_run)
            except Exception as exc:  # a bug below must refuse the request, not take the node down
                self.get_logger().error(f"planner failed on a {MODE_NAMES.get(mode, mode)} request:\n"
                                        + traceback.format_exc())
                error = f"internal error: {type(exc).__name__}: {exc}"
        accepted = plan is not None and plan.accepted
        message = plan.message if plan is not None else error
        report = plan.report if plan is not None else None
        out = {"source": source, "mode": MODE_NAMES.get(mode, str(mode)), "dry_run": bool(dry_run),
               "accepted": accepted, "message": message,
               "trajectory_id": plan.trajectory_id if accepted else "",
               "n_samples": int(plan.times.size) if accepted else 0,
               "duration_s": float(plan.duration_s) if accepted else 0.0,
               # 1 / median interval has rounding noise (999.9999999999991): keep 12 significant digits
               "sample_rate": float(f"{plan.sample_rate:.12g}") if accepted else 0.0,
               "start_time_s": None, "first_index": None, "limits_digest": self.limits_digest,
               "report_json": report.to_json() if report is not None else ""}
        if accepted and not dry_run:
            t0_ns = self.get_clock().now().nanoseconds + int(round(self.start_delay_s * 1e9))
            out["first_index"] = self._execute(plan, t0_ns, out["sample_rate"])
            out["start_time_s"] = t0_ns * 1e-9
        with self._lock:
            if accepted:
                self._warn = False
                if dry_run:
                    self._dry_runs += 1
                else:
                    self._accepted += 1
            else:
                self._warn = True
                self._refused += 1
            self._last_message = message
        doc = {k: v for k, v in out.items() if k != "report_json"}
        doc["report"] = json.loads(out["report_json"]) if out["report_json"] else None
        self._report_pub.publish(String(data=json.dumps(doc)))
        what = f"[{source} {out['mode']}{' dry run' if dry_run else ''}]"
        if accepted:
            when = (f", sample 0 due in {self.start_delay_s:.3f} s, setpoint index {out['first_index']}"
                    if not dry_run else " (nothing published)")
            self.get_logger().info(f"accepted {what} {plan.trajectory_id}: {out['n_samples']} samples, "
                                   f"{out['duration_s']:.3f} s{when}: {message}")
        else:
            self.get_logger().warning(f"refused {what}: {message}")
        return out

    # ------------------------------------------------------------------------------------------- publishing
    def _execute(self, plan, t0_ns: int, rate: float) -> int:
        """Publish an accepted plan: the ActuatorTrajectory now, the setpoint blocks now or when due."""
        traj = ActuatorTrajectory()
        traj.header.stamp = stamp_at(t0_ns)
        traj.header.frame_id = "base"
        traj.trajectory_id = plan.trajectory_id
        traj.sample_rate = rate
        traj.actuators = list(ACTUATORS)
        traj.lengths = as_float64_array(plan.lengths)
        traj.velocities = as_float64_array(plan.velocities)
        traj.limits_digest = plan.report.limits_digest
        n = plan.times.size
        with self._lock:
            first = self._next_index
            self._next_index += n
            self._last_id = plan.trajectory_id
            self._start_pose = {plan.trajectory_id: np.asarray(plan.poses[0], dtype=float).copy()}
            self._busy_until_ns = t0_ns + int(round(float(plan.times[-1]) * 1e9))
        blocks = []
        for k in range(0, n, self.block_size):
            msg = make_sample_block(stamp_at(t0_ns, plan.times[k]), "base", rate, POSE_CHANNELS,
                                    POSE_UNITS, first + k, plan.poses[k:k + self.block_size])
            blocks.append((t0_ns + int(round(float(plan.times[k]) * 1e9)), msg))
        self._traj_pub.publish(traj)
        if self.pace_setpoints:
            with self._lock:
                self._pending.extend(blocks)
        else:
            for _, msg in blocks:
                self._setpoint_pub.publish(msg)
        return first

    def _on_feedback(self, msg: SampleBlock):
        n = len(msg.data) // 6
        if n and list(msg.channels) == list(ACTUATORS):
            self._feedback = np.asarray(msg.data[(n - 1) * 6:n * 6], dtype=float)

    def _on_bridge_status(self, msg: String):
        try:
            doc = json.loads(msg.data)
        except ValueError:
            return
        tid, event = doc.get("trajectory_id"), doc.get("event")
        if event not in ("refused", "aborted") or tid not in self._start_pose:
            return
        start = self._start_pose.pop(tid)
        pose, how = start, "its start pose (nothing moved)"
        if event == "aborted":
            final = doc.get("final_lengths")
            lengths = np.asarray(final, dtype=float) if final is not None and len(final) == 6 else self._feedback
            if lengths is None:
                how = "its start pose (no actuator feedback seen: the next plan is checked against it by the bridge)"
            else:
                try:
                    pose = forward_kinematics(self.planner.datum, lengths[None], initial=start[None])[0]
                    how = ("the lengths at rest after the stop" if final is not None else "the actuator feedback") + \
                        " (forward kinematics)"
                except KinematicsError as exc:
                    how = f"its start pose (the feedback has no pose: {exc})"
        with self._lock:
            cancelled = tid == self._last_id
            if cancelled:
                self._busy_until_ns = 0
                self._pending.clear()  # the rest of its setpoints will not be executed
            self.planner.current_pose = np.asarray(pose, dtype=float).copy()
            self._warn = True
            self._last_message = f"the bridge {event} {tid}: current pose from {how}"
        self.get_logger().warn(self._last_message)

    def _publish_due_blocks(self):
        now_ns = self.get_clock().now().nanoseconds
        with self._lock:
            while self._pending and self._pending[0][0] <= now_ns:
                self._setpoint_pub.publish(self._pending.popleft()[1])

    def _publish_diagnostics(self):
        now = self.get_clock().now()
        with self._lock:
            busy = now.nanoseconds < self._busy_until_ns or bool(self._pending)
            if self._warn:
                level, message = "WARN", f"last request refused: {self._last_message}"
            else:
                level = "OK"
                message = (f"executing {self._last_id}, {(self._busy_until_ns - now.nanoseconds) * 1e-9:.3f} s left"
                           if busy else "idle")
            values = {
                "plans_accepted": self._accepted,
                "plans_refused": self._refused,
                "dry_runs_accepted": self._dry_runs,
                "busy": busy,
                "current_pose": [float(v) for v in self.planner.current_pose],
                "last_message": self._last_message,
                "last_trajectory_id": self._last_id,
                "limits_digest": self.limits_digest,
                "next_setpoint_index": self._next_index,
                "pending_setpoint_blocks": len(self._pending),
                "clearance": "on" if self.planner.table is not None else "off",
            }
        arr = DiagnosticArray()
        arr.header.stamp = now.to_msg()
        arr.status = [diagnostic_status("planner", "hexapod", level, message, values)]
        self._diag_pub.publish(arr)


def main(args=None) -> int:
    return run_node(PlannerNode, args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
