"""The Galil bridge node: the planner's joint-space trajectories to the DMC-4080, actuator feedback back.

    ros2 run hexapod_ros galil_bridge --ros-args -p host:=192.168.1.10
    ros2 run hexapod_ros galil_bridge --ros-args -p fake:=true        # a fake controller in this process

Subscribes ``/hexapod/actuator_trajectory`` (ActuatorTrajectory, transient local). Each new trajectory is checked
again here (:class:`~hexapod_ros.hardware.galil.ContourStreamer`: stroke, speed and acceleration from this node's
own hexapod config; nothing outside them is sent, whoever published it), decimated to the contour segment rate,
pre-loaded, and released at the due time of its sample 0 (its header stamp), which raises the trigger output.
Publishes ``~/status`` (std_msgs/String JSON per trajectory: ``refused``, ``triggered`` with the ROS time of the
release, ``done``, ``aborted`` with the reason and the lengths once at rest, ``final_lengths``),
``/hexapod/actuator_feedback`` (SampleBlock of lengths a1..a6 in m, polled with the limit switches on a second
connection, moving or not: a switch active at rest is an ERROR in diagnostics and refuses the next trajectory),
``/joint_states`` and ``/diagnostics``. Services ``~/stop`` (ST then AB) and
``~/home`` (std_srvs/Trigger). With ``fake: true`` it also publishes the fake's true actuator lengths at the servo
rate on ``/fake/actuator_truth`` (for the fake load cell; never on real hardware).
"""
from __future__ import annotations

import json
import queue
import sys
import threading
import time

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from hexapod_msgs.msg import ActuatorTrajectory, SampleBlock
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from hexapod_ros.config import ConfigError
from hexapod_ros.core.geometry import load_hexapod
from hexapod_ros.hardware.twin_source import TRUTH_TOPIC
from hexapod_ros.hardware.galil import (ALL, ContourStreamer, GalilClient, GalilError, StreamAborted,
                                        TrajectoryRejected, axis_name)
from hexapod_ros.nodes.common import (ParameterError, declare_parameters, diagnostic_status, latched_qos,
                                      make_sample_block, run_node, stream_qos)

__all__ = ["GalilBridgeNode", "main", "FEEDBACK_TOPIC", "TRUTH_TOPIC"]

FEEDBACK_TOPIC = "/hexapod/actuator_feedback"
ACTUATORS = ("a1", "a2", "a3", "a4", "a5", "a6")

PARAMETERS = {
    "host": ("127.0.0.1", "controller address"),
    "port": (23, "controller TCP port"),
    "fake": (False, "start a fake DMC-4080 in this process on an ephemeral port (host/port ignored)"),
    "fake_motion_delay_s": (0.0411, "fake only: s between the trigger and the start of motion"),
    "hexapod_config": ("", "hexapod YAML ('' = config/hexapod.yaml): the limits this node checks itself"),
    "segment_ms": (2.0, "contour segment, ms (2**n servo samples)"),
    "trigger_output": (1, "digital output raised at the first segment (0 = none)"),
    "max_position_error_m": (0.005, "following error that stops the motion, m"),
    "late_tolerance_s": (0.05, "a trajectory whose sample 0 was due longer ago than this is refused"),
    "feedback_rate_hz": (50.0, "actuator feedback polling rate"),
    "planner_timeout_s": (5.0, "stop a running motion when the planner's /diagnostics, once seen, go silent this "
                               "long (0 = never)"),
    "diagnostics_period_s": (1.0, "s"),
    "thread_switch_interval_s": (0.0005, "Python thread switch interval for this process (sys.setswitchinterval): "
                                         "how soon the streaming thread sees a lost link or a stop"),
}


def limit_text(forward, reverse) -> str:
    """'' when no switch is active, else e.g. 'forward limit switch active on actuator C (actuator 3)'."""
    hits = [f"{'forward' if forward[i] else 'reverse'} limit switch active on actuator {axis_name(i)}"
            for i in range(len(forward)) if forward[i] or reverse[i]]
    return "; ".join(hits)


class GalilBridgeNode(Node):
    def __init__(self, **kwargs):
        super().__init__("galil_bridge", **kwargs)
        p = self.p = declare_parameters(self, PARAMETERS)
        # The streaming thread must get the interpreter within a fraction of a 2 ms segment to see a lost link or
        # a stop request: Python's default 5 ms thread switch interval lets the executor's threads hold it longer.
        # It is the interpreter's setting: restored when the node is destroyed (other nodes may share the process).
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch_interval, p["thread_switch_interval_s"]))
        try:
            self.hexapod = load_hexapod(p["hexapod_config"] or None)
        except (ConfigError, OSError) as exc:
            raise ParameterError(f"parameter 'hexapod_config': {exc}") from exc
        self.fake = None
        host, port = p["host"], p["port"]
        if p["fake"]:
            from hexapod_ros.hardware.fake_galil import FakeGalil
            self.fake = FakeGalil(self.hexapod, motion_delay=p["fake_motion_delay_s"]).start()
            host, port = "127.0.0.1", self.fake.port
        try:
            self.client = GalilClient(host, port, hexapod=self.hexapod).connect()
            self.poller = GalilClient(host, port, hexapod=self.hexapod).connect()
            self.client.servo_on()
        except (GalilError, OSError) as exc:
            self._close_hardware()
            raise ParameterError(f"cannot reach the controller at {host}:{port}: {exc}") from exc
        self.streamer = ContourStreamer(self.client, dt_ms=p["segment_ms"],
                                        trigger_output=p["trigger_output"] or None,
                                        max_position_error=p["max_position_error_m"])
        self._lock = threading.Lock()
        self._state = {"busy": False, "last": "idle", "level": "OK", "done": 0, "aborted": 0, "refused": 0,
                       "limits": ""}
        self._queue: queue.Queue = queue.Queue()
        self._seen: set = set()
        self._arrived: dict = {}  # trajectory_id -> ROS time it arrived (ns)
        self._fb_index = 0
        self._truth_index = 0
        self._truth_since = None
        # ROS time = monotonic + offset (the controller's and the fake's clocks are monotonic)
        self._offset_ns = self.get_clock().now().nanoseconds - time.monotonic_ns()
        work, timers = ReentrantCallbackGroup(), MutuallyExclusiveCallbackGroup()
        self._status_pub = self.create_publisher(String, "~/status", stream_qos(100))
        self._fb_pub = self.create_publisher(SampleBlock, FEEDBACK_TOPIC, stream_qos(1000))
        self._js_pub = self.create_publisher(JointState, "/joint_states", 10)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._truth_pub = self.create_publisher(SampleBlock, TRUTH_TOPIC, stream_qos(1000)) if self.fake else None
        self.create_subscription(ActuatorTrajectory, "/hexapod/actuator_trajectory", self._on_trajectory,
                                 latched_qos(), callback_group=work)
        self._planner_seen = None  # monotonic time of the planner's last /diagnostics
        self._stale_reason = None
        # the watchdog has its own group: a busy feedback poll must not make a live planner look stale
        watch = MutuallyExclusiveCallbackGroup()
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10, callback_group=watch)
        if p["planner_timeout_s"] > 0:
            self.create_timer(0.1, self._watch_planner, callback_group=watch)
        self.create_service(Trigger, "~/stop", self._on_stop, callback_group=work)
        self.create_service(Trigger, "~/home", self._on_home, callback_group=work)
        self.create_timer(1.0 / p["feedback_rate_hz"], self._poll, callback_group=timers)
        self.create_timer(p["diagnostics_period_s"], self._diagnostics, callback_group=timers)
        if self.fake:
            self.create_timer(0.05, self._publish_truth, callback_group=timers)
        self._worker = threading.Thread(target=self._work, daemon=True)
        self._worker.start()
        self.get_logger().info(f"ready: controller {self.client.identity!r} at {host}:{port}"
                               f"{' (fake)' if self.fake else ''}, segments {p['segment_ms']:g} ms")

    # ----------------------------------------------------------------------------------------------- trajectories
    def _on_trajectory(self, msg: ActuatorTrajectory):
        if msg.trajectory_id in self._seen:
            return  # a latched re-delivery
        self._seen.add(msg.trajectory_id)
        self._arrived[msg.trajectory_id] = self.get_clock().now().nanoseconds
        self._queue.put(msg)

    def _status(self, tid: str, event: str, **extra):
        doc = {"trajectory_id": tid, "event": event, **extra}
        self._status_pub.publish(String(data=json.dumps(doc)))
        with self._lock:
            self._state["last"] = f"{tid}: {event}" + (f": {extra['message']}" if "message" in extra else "")
            if event in ("done", "aborted", "refused"):
                self._state[event] += 1
                self._state["level"] = "OK" if event == "done" else ("ERROR" if event == "aborted" else "WARN")
        if event in ("aborted", "refused"):
            self.get_logger().error(self._state["last"])

    def _work(self):
        while self.context.ok():
            try:
                msg = self._queue.get(timeout=0.2)
            except queue.Empty:
                continue
            self._run(msg)

    def _run(self, msg: ActuatorTrajectory):
        tid = msg.trajectory_id
        n = len(msg.lengths) // 6
        lengths = np.asarray(msg.lengths, dtype=float).reshape(n, 6) if n else np.zeros((0, 6))
        if list(msg.actuators) != list(ACTUATORS) or n * 6 != len(msg.lengths) or n < 2:
            self._status(tid, "refused", message=f"expected actuators {list(ACTUATORS)} and N x 6 lengths, got "
                                                 f"{list(msg.actuators)} and {len(msg.lengths)} values")
            return
        step = msg.sample_rate * self.p["segment_ms"] / 1000.0
        if abs(step - round(step)) > 1e-9 or round(step) < 1:
            self._status(tid, "refused", message=f"{msg.sample_rate:g} Hz does not divide into {self.p['segment_ms']:g}"
                                                 " ms segments")
            return
        step = int(round(step))
        if (n - 1) % step:  # keep the last sample: pad the end at rest
            lengths = np.vstack([lengths, np.repeat(lengths[-1:], step - (n - 1) % step, axis=0)])
        seg = lengths[::step]
        due_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        now_ns = self.get_clock().now().nanoseconds
        late = (now_ns - due_ns) * 1e-9
        if late > self.p["late_tolerance_s"]:
            self._status(tid, "refused", message=f"arrived {late:.3f} s after its sample 0 was due")
            return
        with self._lock:
            self._state["busy"] = True
        try:
            try:
                active = limit_text(*self.client.limit_switches())
            except (GalilError, OSError) as exc:
                self._status(tid, "refused", message=f"cannot read the limit switches: {exc}")
                return
            if active:
                self._status(tid, "refused", message=active)
                return
            try:
                self.streamer.plan(seg, self.client.positions_counts())  # refuse before waiting
            except TrajectoryRejected as exc:
                self._status(tid, "refused", message=str(exc))
                return
            ready_ns = self.get_clock().now().nanoseconds  # checked; the pre-load starts

            def released(t_mono):
                # when the trajectory arrived and when its check ended, before the due time: a late release says
                # which step ate the start delay
                arrived = self._arrived.pop(tid, None)
                self._status(tid, "triggered", stamp_ns=int(t_mono * 1e9) + self._offset_ns, due_ns=due_ns,
                             arrived_before_due_s=None if arrived is None else (due_ns - arrived) * 1e-9,
                             checked_before_due_s=(due_ns - ready_ns) * 1e-9)
            # pre-load the (paused) buffer now, release it when sample 0 is due
            rep = self.streamer.run(seg, on_release=released, release_at=(due_ns - self._offset_ns) * 1e-9)
            self._status(tid, "done", segments=rep.segments, min_queued=rep.min_queued, underruns=rep.underruns)
        except TrajectoryRejected as exc:
            self._status(tid, "refused", message=str(exc))
        except (StreamAborted, GalilError, OSError) as exc:
            reason, self._stale_reason = self._stale_reason, None
            extra = {}
            settled = self._settled_lengths()
            if settled is not None:
                extra["final_lengths"] = [float(v) for v in settled]
            self._status(tid, "aborted", message=f"{reason} ({exc})" if reason else str(exc), **extra)
        finally:
            with self._lock:
                self._state["busy"] = False

    def _settled_lengths(self, timeout: float = 2.0, period: float = 0.02):
        """The actuator lengths once the axes have come to rest after a stop (two reads 20 ms apart within a
        count), or None if the controller cannot be read or they still move after ``timeout`` s."""
        end, last = time.monotonic() + timeout, None
        while time.monotonic() < end:
            try:
                now = self.poller.positions_counts()
            except (GalilError, OSError):
                return None
            if last is not None and np.abs(now - last).max() <= 1:
                return self.poller.scale.to_metres(now)
            last = now
            time.sleep(period)
        return None

    def _on_diagnostics(self, msg: DiagnosticArray):
        if any(st.name == "planner" for st in msg.status):
            self._planner_seen = time.monotonic()

    def _watch_planner(self):
        seen = self._planner_seen
        if self._state["busy"] and seen is not None and time.monotonic() - seen > self.p["planner_timeout_s"]:
            self._stale_reason = (f"the planner went silent (no /diagnostics for "
                                  f"{time.monotonic() - seen:.1f} s): motion stopped")
            self.streamer.stop()

    # ---------------------------------------------------------------------------------------------- services
    def _on_stop(self, request, response):
        self.streamer.stop()
        try:
            if not self._state["busy"]:
                self.poller.stop()
            response.success, response.message = True, "stop sent (ST, AB)"
        except (GalilError, OSError) as exc:
            response.success, response.message = False, f"could not send ST/AB: {exc}"
        return response

    def _on_home(self, request, response):
        if self._state["busy"]:
            response.success, response.message = False, "refused: a trajectory is running"
            return response
        try:
            self.client.home()
            response.success, response.message = True, "homed on the home switches; positions defined"
        except (GalilError, OSError) as exc:
            response.success, response.message = False, str(exc)
        return response

    # --------------------------------------------------------------------------------------------- feedback
    def _poll(self):
        """Actuator lengths and the limit switches, at ``feedback_rate_hz``, moving or not: a switch tripped at
        rest (an actuator pushed by hand, a switch failing) is reported too, and blocks the next trajectory."""
        c = self.poller
        try:
            tp, lf, lr = c.commands([f"TP {ALL}", c._limit_query("F"), c._limit_query("R")])
            L = c.scale.to_metres(c._six_ints(tp, "TP"))
            fwd, rev = c._parse_limits(lf, lr)
        except (GalilError, OSError) as exc:
            with self._lock:
                self._state["level"], self._state["last"] = "ERROR", f"feedback lost: {exc}"
            return
        active = limit_text(fwd, rev)
        with self._lock:
            if active and active != self._state["limits"]:
                self._state["level"], self._state["last"] = "ERROR", active
                self.get_logger().error(active)
            elif not active and self._state["limits"]:
                self._state["level"], self._state["last"] = "OK", "limit switches clear"
            self._state["limits"] = active
        now = self.get_clock().now()
        self._fb_pub.publish(make_sample_block(now.to_msg(), "base", self.p["feedback_rate_hz"], ACTUATORS,
                                               ["m"] * 6, self._fb_index, L[None, :]))
        self._fb_index += 1
        js = JointState()
        js.header.stamp = now.to_msg()
        js.name = list(ACTUATORS)
        js.position = [float(v) for v in L]
        self._js_pub.publish(js)

    def _publish_truth(self):
        t, L = self.fake.true_length_log(since=self._truth_since)
        if t.size == 0:
            return
        self._truth_since = float(t[-1])
        rate = 1e6 / self.fake.sample_time_us * 1.0 / max(1, self.fake.log_every)
        stamp_ns = int(t[0] * 1e9) + self._offset_ns
        self._truth_pub.publish(make_sample_block(Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000),
                                                  "base", rate, ACTUATORS, ["m"] * 6, self._truth_index, L))
        self._truth_index += L.shape[0]

    def _diagnostics(self):
        with self._lock:
            st = dict(self._state)
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [diagnostic_status("galil_bridge", "DMC-4080", st["level"], st["last"],
                                        {k: st[k] for k in ("busy", "done", "aborted", "refused", "limits")})]
        self._diag_pub.publish(arr)

    def _close_hardware(self):
        for name in ("client", "poller"):
            c = getattr(self, name, None)
            if c is not None:
                try:
                    c.close()
                except Exception:  # noqa: BLE001 - closing on the way out
                    pass
        if self.fake is not None:
            self.fake.close()

    def destroy_node(self):
        if hasattr(self, "streamer"):
            self.streamer.stop()
        self._close_hardware()
        if hasattr(self, "_switch_interval"):
            sys.setswitchinterval(self._switch_interval)
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(GalilBridgeNode, args, threads=3)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
