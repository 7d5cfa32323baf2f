"""The campaign runner's wires: the rclpy side of :class:`hexapod_ros.app.campaign_loop.CampaignGraph`.

The procedure is :class:`hexapod_ros.app.campaign_loop.CampaignLoop`, the abort rules
:class:`hexapod_ros.app.abort_watch.AbortWatcher`. Here: the planner's ``~/plan``, the load cell's ``~/tare``, the
bridge's ``~/stop`` and ``~/home``, the recorder's ``~/stop``; ``/hexapod/setup`` and ``/hexapod/experiment``
published; ``/diagnostics``, the bridge's status, ``/loadcell/wrench`` and ``/loadcell/saturation`` heard. A plain
rclpy node without ``main``, used by ``hexapod-run`` (:mod:`hexapod_ros.cli.run`) and :mod:`hexapod_ros.nodes.runner`.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from hexapod_msgs.msg import ExperimentEvent, SampleBlock
from hexapod_msgs.srv import PlanMotion
from rclpy.node import Node
from std_msgs.msg import String
from std_srvs.srv import Trigger

from hexapod_ros.app.abort_watch import WATCHED, AbortWatcher
from hexapod_ros.app.campaign_loop import CampaignLoop, ExperimentOutcome, PlanAnswer, RunnerError
from hexapod_ros.app.campaign_signals import CampaignSignals
from hexapod_ros.contract import (BRIDGE_STATUS_TOPIC, CONTRACT_TOPICS, DIAGNOSTICS_TOPIC, EVENT_TOPIC,
                                  SATURATION_TOPIC, SETUP_TOPIC, WRENCH_TOPIC, relative)
from hexapod_ros.nodes.common import qos, stamp_at

__all__ = ["CampaignRunner", "RunnerError", "ExperimentOutcome", "WATCHED"]


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class CampaignRunner(Node):
    def __init__(self, *, planner: str = "planner", bridge: str = "galil_bridge", loadcell: str = "loadcell",
                 recorder: str = "recorder", watch=WATCHED, abort_on_saturation: bool = True,
                 diagnostics_timeout_s: float = 10.0, error_grace_s: float = 10.0, **kwargs):
        super().__init__("runner", **kwargs)
        self.recorder = recorder  # the node that must record the contract's topics ('' = none required)
        self.bridge = bridge
        self.watcher = AbortWatcher(watch, abort_on_saturation=abort_on_saturation,
                                    diagnostics_timeout_s=diagnostics_timeout_s,
                                    on_trip=lambda who, m: self.get_logger().error(f"abort: {who}: {m}"))
        self.loop = CampaignLoop(self, self.watcher, error_grace_s=error_grace_s)
        self.signals = CampaignSignals(self.watcher)
        self._status = self.signals.statuses  # the bridge's statuses (JSON objects), in arrival order
        self._plan = self.create_client(PlanMotion, f"{planner}/plan")
        self._tare = self.create_client(Trigger, f"{loadcell}/tare")
        self._bridge_stop = self.create_client(Trigger, f"{bridge}/stop")
        self._bridge_home = self.create_client(Trigger, f"{bridge}/home")
        self._recorder_stop = self.create_client(Trigger, f"{recorder}/stop") if recorder else None
        self._setup_pub = self.create_publisher(String, relative(SETUP_TOPIC), qos(SETUP_TOPIC))
        self._event_pub = self.create_publisher(ExperimentEvent, relative(EVENT_TOPIC), qos(EVENT_TOPIC))
        self.create_subscription(String, f"{bridge}/status", self._on_status, qos(BRIDGE_STATUS_TOPIC))
        self.create_subscription(SampleBlock, relative(WRENCH_TOPIC), self._on_wrench, qos(WRENCH_TOPIC))
        self.create_subscription(SampleBlock, relative(SATURATION_TOPIC), self._on_saturation, qos(SATURATION_TOPIC))
        self.create_subscription(DiagnosticArray, relative(DIAGNOSTICS_TOPIC), self._on_diagnostics, 100)

    # ----------------------------------------------------------------- the watcher (the tests read its state here)
    @property
    def _armed_ns(self):
        return self.watcher.armed_ns

    @_armed_ns.setter
    def _armed_ns(self, value):
        self.watcher.armed_ns = value

    @property
    def _abort_on_saturation(self) -> bool:
        return self.watcher.abort_on_saturation

    @property
    def _last_wrench_ns(self) -> int:
        return self.signals.last_wrench_ns

    @property
    def interrupted(self):
        return self.watcher.interrupted

    def request_abort(self, who: str, message: str) -> None:
        """Abort the running experiment (if any) and start no other (a signal, an operator)."""
        self.watcher.request_abort(who, message)

    def fault(self):
        return self.watcher.fault()

    # ---------------------------------------------------------------------------------------------- callbacks
    def _on_diagnostics(self, msg: DiagnosticArray):
        for st in msg.status:
            level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
            self.watcher.on_diagnostics(st.name, level, st.message, {kv.key: kv.value for kv in st.values})

    def _on_saturation(self, msg: SampleBlock):
        self.watcher.on_saturation(msg.data, _ns(msg.header.stamp), msg.first_index)

    def _on_status(self, msg: String):
        try:
            self.signals.on_status(json.loads(msg.data))
        except ValueError:
            return

    def _on_wrench(self, msg: SampleBlock):
        self.signals.on_wrench(_ns(msg.header.stamp), len(msg.data) // max(1, len(msg.channels)), msg.sample_rate)

    # ----------------------------------------------------------------------------- CampaignGraph: the operations
    def now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _call(self, client, request, what: str = "", timeout: float = 30.0, wait_service: float = 10.0):
        """The answer of a service; RunnerError (prefixed with ``what``) when there is none."""
        pre = f"{what}: " if what else ""
        if not client.wait_for_service(timeout_sec=wait_service):
            raise RunnerError(f"{pre}service {client.srv_name} is not available (is the node running?)")
        fut = client.call_async(request)
        deadline = time.monotonic() + timeout
        while not fut.done():
            if time.monotonic() > deadline:
                raise RunnerError(f"{pre}no answer from {client.srv_name} in {timeout:g} s")
            time.sleep(0.01)
        return fut.result()

    def _plan_file(self, trajectory: Path, dry_run: bool) -> PlanAnswer:
        r = self._call(self._plan, PlanMotion.Request(mode=PlanMotion.Request.FILE, file=str(trajectory),
                                                      dry_run=dry_run))
        return PlanAnswer(r.accepted, r.message, r.trajectory_id, r.duration_s)

    def check(self, trajectory: Path) -> PlanAnswer:
        return self._plan_file(trajectory, True)

    def execute(self, trajectory: Path) -> PlanAnswer:
        return self._plan_file(trajectory, False)

    def tare(self) -> tuple:
        res = self._call(self._tare, Trigger.Request())
        return res.success, res.message

    def home_bridge(self) -> tuple:
        res = self._call(self._bridge_home, Trigger.Request(), "home the fake rig", timeout=120.0, wait_service=60.0)
        return res.success, res.message

    def stop_bridge(self, timeout: float = 5.0) -> str:
        """The bridge's ``~/stop``; returns its answer (or why there is none): never raises."""
        try:
            res = self._call(self._bridge_stop, Trigger.Request(), "stop", timeout=timeout, wait_service=2.0)
        except RunnerError as exc:
            return f"no stop answer: {exc}"
        return f"{'stopped' if res.success else 'stop failed'}: {res.message}"

    def close_bag(self, timeout: float = 30.0) -> tuple:
        """Finalise the bag through the recorder's ``~/stop``: (ok, message); (False, why) when there is none."""
        if self._recorder_stop is None:
            return False, "no recorder"
        try:
            res = self._call(self._recorder_stop, Trigger.Request(), "close the bag", timeout=timeout,
                             wait_service=2.0)
        except RunnerError as exc:
            return False, str(exc)
        return bool(res.success), res.message

    def publish_setup(self, text: str) -> None:
        self._setup_pub.publish(String(data=text))

    def publish_event(self, stamp_ns: int, experiment_id: str, kind: int, design_json: str = "") -> None:
        msg = ExperimentEvent(experiment_id=experiment_id, kind=kind, design_json=design_json)
        msg.header.stamp = stamp_at(stamp_ns)
        self._event_pub.publish(msg)

    def wait_status(self, trajectory_id: str, events: tuple, timeout: float):
        return self.signals.wait_status(trajectory_id, events, timeout)

    def wait_wrench_past(self, stamp_ns: int, timeout: float = 60.0) -> bool:
        """Wait until the wrench stream has samples later than ``stamp_ns`` (the fake DAQ may run behind)."""
        return self.signals.wait_wrench_past(stamp_ns, timeout)

    def wait_ready(self, timeout: float = 120.0, dead=None) -> list:
        """Wait for the planner's and the load cell's services (a planner compiles its check kernels on its first
        start: tens of seconds on a fresh install); returns the names still missing. ``dead()``, if given, names a
        node process that has exited (then the wait ends at once)."""
        deadline = time.monotonic() + timeout
        missing = [self._plan, self._tare]
        while missing and time.monotonic() < deadline and self.interrupted is None and not (dead and dead()):
            missing = [c for c in missing if not c.wait_for_service(timeout_sec=0.5)]
        return [c.srv_name for c in missing]

    def recorder_missing(self, timeout: float = 30.0, topics=CONTRACT_TOPICS) -> list:
        """The ``topics`` (default: the contract's) the recorder node has not subscribed to within ``timeout`` s
        ([] when it has, or when no recorder is required): START is only published once all will be recorded."""
        if not self.recorder:
            return []
        deadline = time.monotonic() + timeout
        ns = self.get_namespace()  # this rig's recorder: in this namespace, the topics resolved in it

        def recorded(topic):
            return any(i.node_name == self.recorder and i.node_namespace == ns
                       for i in self.get_subscriptions_info_by_topic(self.resolve_topic_name(relative(topic))))
        while True:
            missing = [t for t in topics if not recorded(t)]
            if not missing or time.monotonic() > deadline or self.interrupted is not None:
                return missing
            time.sleep(0.1)

    # ------------------------------------------------------------------------------------- the procedure's steps
    def prepare_bridge(self, *, fake: bool, timeout: float = 5.0, progress=print) -> None:
        """:meth:`hexapod_ros.app.campaign_loop.CampaignLoop.prepare_bridge`."""
        self.loop.prepare_bridge(fake=fake, timeout=timeout, progress=progress)

    def run_experiment(self, eid: str, trajectory: Path, design_json: str, *, tare_timeout: float = 10.0,
                       progress=print) -> ExperimentOutcome:
        """:meth:`hexapod_ros.app.campaign_loop.CampaignLoop.run_experiment`."""
        return self.loop.run_experiment(eid, trajectory, design_json, tare_timeout=tare_timeout, progress=progress)
