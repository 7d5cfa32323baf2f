"""The campaign runner: the paper's procedure (Testing Facility section) for every experiment of a Part B design.

For each experiment, in recording order: 1-3. check it (the planner's ``~/plan`` with ``dry_run``: the whole safety
check); 4. tare the load cell (``/loadcell/tare``, retried while the platform settles); 5. the recording is armed
(the recorder runs for the whole campaign); START (``/hexapod/experiment``, with the design_json); 6. execute (the
planner's ``~/plan``: it publishes the joint-space trajectory for the Galil bridge and the setpoints); TRIGGER when
the bridge releases the first segment (stamped when sample 0 is due); END after the bridge reports the motion done,
or ABORT on any fault (the bridge aborted or refused, a planner refusal, a timeout). ``/hexapod/setup`` is
published once (transient local) before the first experiment.

:class:`CampaignRunner` is a plain rclpy node used by ``hexapod-run`` (:mod:`hexapod_ros.cli.run`).
"""
from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from hexapod_msgs.msg import ExperimentEvent, SampleBlock
from hexapod_msgs.srv import PlanMotion
from rclpy.node import Node
from std_msgs.msg import String
from std_srvs.srv import Trigger

from hexapod_ros.nodes.common import latched_qos, stamp_at, stream_qos

__all__ = ["CampaignRunner", "RunnerError", "ExperimentOutcome"]


class RunnerError(RuntimeError):
    """The campaign cannot go on: what failed, at which step, for which experiment."""


@dataclass
class ExperimentOutcome:
    experiment_id: str
    ok: bool
    message: str
    trigger_ns: int = 0
    end_ns: int = 0
    steps: list = field(default_factory=list)


class CampaignRunner(Node):
    def __init__(self, *, planner: str = "/planner", bridge: str = "/galil_bridge", loadcell: str = "/loadcell",
                 recorder: str = "recorder", **kwargs):
        super().__init__("runner", **kwargs)
        self._recorder = recorder  # the node that must record the contract's topics ('' = none required)
        self._plan = self.create_client(PlanMotion, f"{planner}/plan")
        self._tare = self.create_client(Trigger, f"{loadcell}/tare")
        self._setup_pub = self.create_publisher(String, "/hexapod/setup", latched_qos())
        self._event_pub = self.create_publisher(ExperimentEvent, "/hexapod/experiment", stream_qos(100))
        self._status: list = []
        self._cond = threading.Condition()
        self.create_subscription(String, f"{bridge}/status", self._on_status, stream_qos(100))
        self._last_wrench_ns = 0
        self.create_subscription(SampleBlock, "/loadcell/wrench", self._on_wrench, stream_qos(1000))

    # ------------------------------------------------------------------------------------------ plumbing
    def _on_status(self, msg: String):
        with self._cond:
            self._status.append(json.loads(msg.data))
            self._cond.notify_all()

    def _on_wrench(self, msg: SampleBlock):
        n = len(msg.data) // max(1, len(msg.channels))
        end = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec + int((n - 1) / msg.sample_rate * 1e9)
        with self._cond:
            self._last_wrench_ns = max(self._last_wrench_ns, end)
            self._cond.notify_all()

    def wait_ready(self, timeout: float = 120.0) -> list:
        """Wait for the planner's and the load cell's services (a planner compiles its check kernels on its first
        start: tens of seconds on a fresh install); returns the names still missing."""
        deadline = time.monotonic() + timeout
        missing = [c for c in (self._plan, self._tare)]
        while missing and time.monotonic() < deadline:
            missing = [c for c in missing if not c.wait_for_service(timeout_sec=0.5)]
        return [c.srv_name for c in missing]

    def recorder_missing(self, timeout: float = 30.0) -> list:
        """The contract topics the recorder node has not subscribed to within ``timeout`` s ([] when it has, or when
        no recorder is required): START is only published once every event and sample will be recorded."""
        from hexapod_ros.io.bags import CONTRACT_TOPICS
        if not self._recorder:
            return []
        deadline = time.monotonic() + timeout
        while True:
            missing = [t for t in CONTRACT_TOPICS
                       if not any(i.node_name == self._recorder for i in self.get_subscriptions_info_by_topic(t))]
            if not missing or time.monotonic() > deadline:
                return missing
            time.sleep(0.1)

    def _call(self, client, request, what: str, timeout: float = 30.0):
        if not client.wait_for_service(timeout_sec=10.0):
            raise RunnerError(f"{what}: service {client.srv_name} is not available (is the node running?)")
        fut = client.call_async(request)
        deadline = time.monotonic() + timeout
        while not fut.done():
            if time.monotonic() > deadline:
                raise RunnerError(f"{what}: no answer from {client.srv_name} in {timeout:g} s")
            time.sleep(0.01)
        return fut.result()

    def _event(self, stamp_ns: int, eid: str, kind: int, design_json: str = ""):
        msg = ExperimentEvent(experiment_id=eid, kind=kind, design_json=design_json)
        msg.header.stamp = stamp_at(stamp_ns)
        self._event_pub.publish(msg)

    def _wait_status(self, tid: str, events: tuple, timeout: float):
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for s in self._status:
                    if s.get("trajectory_id") == tid and s.get("event") in events:
                        return s
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)

    def wait_wrench_past(self, stamp_ns: int, timeout: float = 60.0) -> bool:
        """Wait until the wrench stream has samples later than ``stamp_ns`` (the fake DAQ may run behind)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._last_wrench_ns <= stamp_ns:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True

    # -------------------------------------------------------------------------------------------- the run
    def publish_setup(self, text: str) -> None:
        self._setup_pub.publish(String(data=text))

    def run_experiment(self, eid: str, trajectory: Path, design_json: str, *, tare_timeout: float = 10.0,
                       progress=print) -> ExperimentOutcome:
        out = ExperimentOutcome(eid, False, "")
        now = lambda: self.get_clock().now().nanoseconds  # noqa: E731
        # 1-3. simulate and check
        chk = self._call(self._plan, PlanMotion.Request(mode=PlanMotion.Request.FILE, file=str(trajectory),
                                                        dry_run=True), f"{eid}: check")
        if not chk.accepted:
            out.message = f"refused by the safety check: {chk.message}"
            return out
        out.steps.append("checked")
        # 4. tare (the load cell refuses while the platform moves or settles: retry). Its data must reach the
        # present first: a simulated DAQ may run behind the wall clock.
        if not self.wait_wrench_past(now() - int(0.3e9), timeout=120.0):
            out.message = "the load cell's wrench stream is not live (no samples within 0.3 s of now)"
            return out
        deadline = time.monotonic() + tare_timeout
        while True:
            res = self._call(self._tare, Trigger.Request(), f"{eid}: tare")
            if res.success:
                break
            if time.monotonic() > deadline:
                out.message = f"tare refused: {res.message}"
                return out
            time.sleep(0.2)
        out.steps.append("tared")
        # 5. arm the recording (the recorder subscribed to every contract topic), START, then 6. execute
        missing = self.recorder_missing(30.0)
        if missing:
            out.message = (f"the recorder node '{self._recorder}' has not subscribed to {', '.join(missing)} after "
                           "30 s: nothing of this experiment would be recorded (is the recorder running?)")
            return out
        self._event(now(), eid, ExperimentEvent.START, design_json)
        res = self._call(self._plan, PlanMotion.Request(mode=PlanMotion.Request.FILE, file=str(trajectory)),
                         f"{eid}: execute")
        if not res.accepted:
            self._event(now(), eid, ExperimentEvent.ABORT)
            out.message = f"the planner refused the motion: {res.message}"
            return out
        tid = res.trajectory_id
        progress(f"{eid}: executing {tid} ({res.duration_s:.1f} s)")
        s = self._wait_status(tid, ("triggered", "refused", "aborted"), 10.0 + 5.0)
        if s is None or s["event"] != "triggered":
            self._event(now(), eid, ExperimentEvent.ABORT)
            out.message = ("the Galil bridge did not start the motion" if s is None
                           else f"the Galil bridge {s['event']} it: {s.get('message', '')}")
            return out
        out.trigger_ns = int(s["due_ns"])  # the contract: TRIGGER when the first setpoint sample is due
        self._event(out.trigger_ns, eid, ExperimentEvent.TRIGGER)
        late_ms = (int(s.get("stamp_ns", out.trigger_ns)) - out.trigger_ns) * 1e-6
        # a late release is a delay of this experiment's motion behind its recorded command (the contract leaves
        # it in the data, for the identification and the diagnosis): say it
        timing = ""
        if s.get("arrived_before_due_s") is not None:
            timing = (f" (the trajectory reached the bridge {s['arrived_before_due_s']:.2f} s and was checked "
                      f"{s.get('checked_before_due_s', float('nan')):.2f} s before it was due)")
        progress(f"{eid}: trigger raised {late_ms:.1f} ms after sample 0 was due{timing}")
        s = self._wait_status(tid, ("done", "aborted"), res.duration_s + 30.0)
        out.end_ns = max(now(), out.trigger_ns + int(res.duration_s * 1e9))
        if s is None or s["event"] != "done":
            self._event(now(), eid, ExperimentEvent.ABORT)
            out.message = ("no end of motion from the Galil bridge" if s is None
                           else f"motion aborted: {s.get('message', '')}")
            return out
        self._event(out.end_ns, eid, ExperimentEvent.END)
        out.ok, out.message = True, "done"
        out.steps.append("executed")
        return out
