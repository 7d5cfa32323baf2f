"""The campaign runner: the paper's procedure (Testing Facility section) for every experiment of a Part B design.

For each experiment, in recording order: 1-3. check it (the planner's ``~/plan`` with ``dry_run``: the whole safety
check); 4. tare the load cell (``/loadcell/tare``, retried while the platform settles); 5. the recording is armed
(the recorder runs for the whole campaign); START (``/hexapod/experiment``, with the design_json); 6. execute (the
planner's ``~/plan``: it publishes the joint-space trajectory for the Galil bridge and the setpoints); TRIGGER when
the bridge releases the first segment (stamped when sample 0 is due); END after the bridge reports the motion done,
or ABORT on any fault (the bridge aborted or refused, a planner refusal, a timeout). ``/hexapod/setup`` is
published once (transient local) before the first experiment.

Aborts. From START to END the runner watches ``/diagnostics``: an ERROR from the Galil bridge, the DAQ, the load cell
or the recorder (statuses ``galil_bridge``, ``daq``, ``loadcell``, ``recorder``), any of them going silent for
``diagnostics_timeout_s``, a saturated sample on ``/loadcell/saturation``, the bridge's ``stopped``/``error``
status, or :meth:`CampaignRunner.request_abort` (the CLI's SIGINT/SIGTERM) aborts the experiment: the bridge's
``~/stop``, then ABORT; the message names the node and what it said. The caller then closes the bag through the
recorder's ``~/stop`` (:meth:`CampaignRunner.close_bag`). Before START, a watched node at ERROR refuses the
experiment (after ``error_grace_s`` for it to clear).

Homing. :meth:`CampaignRunner.prepare_bridge` before the first experiment: with fake hardware it homes the bridge
(``~/home``); on real hardware it refuses while the bridge's diagnostics say ``homed`` false or ``state``
``stopped``/``error``, naming the service to call. A bridge whose diagnostics carry no ``homed``/``state`` (older
bridges) is taken as it is.

:class:`CampaignRunner` is a plain rclpy node used by ``hexapod-run`` (:mod:`hexapod_ros.cli.run`).
"""
from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from hexapod_msgs.msg import ExperimentEvent, SampleBlock
from hexapod_msgs.srv import PlanMotion
from rclpy.node import Node
from std_msgs.msg import String
from std_srvs.srv import Trigger

from hexapod_ros.io.bags import CONTRACT_TOPICS, SATURATION_TOPIC
from hexapod_ros.nodes.common import latched_qos, stamp_at, stream_qos

__all__ = ["CampaignRunner", "RunnerError", "ExperimentOutcome", "WATCHED"]

#: the /diagnostics statuses whose ERROR aborts a running experiment
WATCHED = ("galil_bridge", "daq", "loadcell", "recorder")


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
    aborted_by: str = ""        # the node (or signal) whose fault aborted it, '' otherwise


class CampaignRunner(Node):
    def __init__(self, *, planner: str = "/planner", bridge: str = "/galil_bridge", loadcell: str = "/loadcell",
                 recorder: str = "recorder", watch=WATCHED, abort_on_saturation: bool = True,
                 diagnostics_timeout_s: float = 10.0, error_grace_s: float = 10.0, **kwargs):
        super().__init__("runner", **kwargs)
        self._recorder = recorder  # the node that must record the contract's topics ('' = none required)
        self._bridge = bridge
        self._plan = self.create_client(PlanMotion, f"{planner}/plan")
        self._tare = self.create_client(Trigger, f"{loadcell}/tare")
        self._bridge_stop = self.create_client(Trigger, f"{bridge}/stop")
        self._bridge_home = self.create_client(Trigger, f"{bridge}/home")
        self._recorder_stop = self.create_client(Trigger, f"/{recorder}/stop") if recorder else None
        self._watch = tuple(watch)
        self._abort_on_saturation = bool(abort_on_saturation)
        self._diag_timeout = float(diagnostics_timeout_s)
        self._error_grace = float(error_grace_s)
        self._diag: dict = {}        # status name -> (level, message, values, monotonic time received)
        self._armed_ns = None        # START stamp of the running experiment (None: none runs)
        self._fault = None           # (who, message): the first fault since START (or a requested abort)
        self._interrupt = None       # (who, message) of request_abort: no further experiment starts
        self._setup_pub = self.create_publisher(String, "/hexapod/setup", latched_qos())
        self._event_pub = self.create_publisher(ExperimentEvent, "/hexapod/experiment", stream_qos(100))
        self._status: list = []
        self._cond = threading.Condition()
        self.create_subscription(String, f"{bridge}/status", self._on_status, stream_qos(100))
        self._last_wrench_ns = 0
        self.create_subscription(SampleBlock, "/loadcell/wrench", self._on_wrench, stream_qos(1000))
        self.create_subscription(SampleBlock, SATURATION_TOPIC, self._on_saturation, stream_qos(1000))
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 100)

    # ------------------------------------------------------------------------------------------ faults
    def _trip(self, who: str, message: str) -> None:
        with self._cond:
            if self._fault is None:
                self._fault = (who, message)
                self.get_logger().error(f"abort: {who}: {message}")
            self._cond.notify_all()

    def request_abort(self, who: str, message: str) -> None:
        """Abort the running experiment (if any) and start no other: for a signal or an operator."""
        with self._cond:
            self._interrupt = self._interrupt or (who, message)
        self._trip(who, message)

    @property
    def interrupted(self):
        """(who, message) of a requested abort, or None."""
        return self._interrupt

    def _on_diagnostics(self, msg: DiagnosticArray):
        now = time.monotonic()
        for st in msg.status:
            if st.name not in self._watch:
                continue
            values = {kv.key: kv.value for kv in st.values}
            with self._cond:
                self._diag[st.name] = (st.level, st.message, values, now)
                armed = self._armed_ns is not None
            if armed and st.level == DiagnosticStatus.ERROR and not self._tolerated(st.name, values):
                self._trip(st.name, f"ERROR: {st.message}")

    def _tolerated(self, name: str, values: dict) -> bool:
        """A load cell's ERROR for saturation alone, when saturation does not abort (it is in the bag)."""
        return not self._abort_on_saturation and name == "loadcell" and values.get("error_cause") == "saturation"

    def _on_saturation(self, msg: SampleBlock):
        if not self._abort_on_saturation or self._armed_ns is None:
            return
        n = sum(1 for v in msg.data if v > 0.5)
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if n and stamp >= (self._armed_ns or 0):
            self._trip("loadcell", f"saturation: {n} saturated sample(s) in the wrench block at index "
                                   f"{msg.first_index} (stamp {stamp * 1e-9:.3f} s)")

    def _check_silent(self) -> None:
        """Trip when a watched node seen before START has published no /diagnostics for diagnostics_timeout_s."""
        now = time.monotonic()
        with self._cond:
            if self._armed_ns is None:
                return
            silent = [(n, now - d[3]) for n, d in self._diag.items() if now - d[3] > self._diag_timeout]
        for name, age in silent:
            self._trip(name, f"no /diagnostics for {age:.1f} s (the node died or hangs?)")

    def fault(self):
        """(who, message) of the fault that aborts the running experiment, or None."""
        self._check_silent()
        with self._cond:
            return self._fault

    def errors_now(self) -> list:
        """[(name, message)] of the watched nodes whose last /diagnostics (within diagnostics_timeout_s) is ERROR."""
        now = time.monotonic()
        with self._cond:
            return [(n, d[1]) for n, d in self._diag.items()
                    if d[0] == DiagnosticStatus.ERROR and now - d[3] <= self._diag_timeout
                    and not self._tolerated(n, d[2])]

    def diagnostics_of(self, name: str):
        """(level, message, values) of the last /diagnostics status ``name``, or None."""
        with self._cond:
            d = self._diag.get(name)
        return None if d is None else d[:3]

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

    def prepare_bridge(self, *, fake: bool, timeout: float = 5.0, progress=print) -> None:
        """Before the first experiment: home a fake rig's bridge; refuse a real one that is not homed or latched
        (RunnerError naming the service to call). A bridge without ``homed``/``state`` values passes."""
        if fake:
            res = self._call(self._bridge_home, Trigger.Request(), "home the fake rig", timeout=120.0,
                             wait_service=60.0)
            if not res.success:
                raise RunnerError(f"{self._bridge}/home refused: {res.message}")
            progress(f"homed the fake rig ({self._bridge}/home: {res.message})")
            return
        deadline = time.monotonic() + timeout
        while self.diagnostics_of("galil_bridge") is None and time.monotonic() < deadline:
            time.sleep(0.1)
        d = self.diagnostics_of("galil_bridge")
        if d is None:
            progress(f"warning: no /diagnostics from the Galil bridge in {timeout:g} s: its homed state is unknown")
            return
        _, message, values = d
        state, homed = values.get("state"), values.get("homed")
        if state in ("stopped", "error"):
            raise RunnerError(f"the Galil bridge is latched {state} ({message}): make the rig safe, then call "
                              f"{self._bridge}/rearm")
        if homed == "false" or state == "not_homed":
            raise RunnerError(f"the Galil bridge is not homed: call {self._bridge}/home")
        if homed is None:
            progress("warning: the Galil bridge does not report 'homed' (an older bridge): homing not checked")

    # ------------------------------------------------------------------------------------------ plumbing
    def _on_status(self, msg: String):
        try:
            s = json.loads(msg.data)
        except ValueError:
            return
        with self._cond:
            self._status.append(s)
            armed = self._armed_ns is not None
            self._cond.notify_all()
        if armed and isinstance(s, dict) and s.get("event") in ("stopped", "error"):
            self._trip("galil_bridge", f"{s['event']}: {s.get('message', '')}")

    def _on_wrench(self, msg: SampleBlock):
        n = len(msg.data) // max(1, len(msg.channels))
        end = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec + int((n - 1) / msg.sample_rate * 1e9)
        with self._cond:
            self._last_wrench_ns = max(self._last_wrench_ns, end)
            self._cond.notify_all()

    def wait_ready(self, timeout: float = 120.0, dead=None) -> list:
        """Wait for the planner's and the load cell's services (a planner compiles its check kernels on its first
        start: tens of seconds on a fresh install); returns the names still missing. ``dead()``, if given, names a
        node process that has exited (then the wait ends at once)."""
        deadline = time.monotonic() + timeout
        missing = [c for c in (self._plan, self._tare)]
        while missing and time.monotonic() < deadline and self._interrupt is None and not (dead and dead()):
            missing = [c for c in missing if not c.wait_for_service(timeout_sec=0.5)]
        return [c.srv_name for c in missing]

    def recorder_missing(self, timeout: float = 30.0, topics=CONTRACT_TOPICS) -> list:
        """The ``topics`` (default: the contract's) the recorder node has not subscribed to within ``timeout`` s
        ([] when it has, or when no recorder is required): START is only published once every event and sample
        will be recorded."""
        if not self._recorder:
            return []
        deadline = time.monotonic() + timeout
        while True:
            missing = [t for t in topics
                       if not any(i.node_name == self._recorder for i in self.get_subscriptions_info_by_topic(t))]
            if not missing or time.monotonic() > deadline or self._interrupt is not None:
                return missing
            time.sleep(0.1)

    def _call(self, client, request, what: str, timeout: float = 30.0, wait_service: float = 10.0):
        if not client.wait_for_service(timeout_sec=wait_service):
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
        """The bridge's first status of ``tid`` with one of ``events``; None after ``timeout``; ``{"event":
        "fault", ...}`` as soon as a fault aborts the experiment."""
        deadline = time.monotonic() + timeout
        while True:
            f = self.fault()
            if f is not None:
                return {"event": "fault", "who": f[0], "message": f[1]}
            with self._cond:
                for s in self._status:
                    if s.get("trajectory_id") == tid and s.get("event") in events:
                        return s
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(min(left, 0.25))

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
        if self._interrupt is not None:
            out.message, out.aborted_by = f"not started: {self._interrupt[0]}: {self._interrupt[1]}", \
                self._interrupt[0]
            return out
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
            out.message = ("not started: " + ": ".join(self._interrupt) if self._interrupt is not None else
                           "the load cell's wrench stream is not live (no samples within 0.3 s of now)")
            return out
        deadline = time.monotonic() + tare_timeout
        while True:
            res = self._call(self._tare, Trigger.Request(), f"{eid}: tare")
            if res.success:
                break
            if time.monotonic() > deadline or self._interrupt is not None:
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
        # no START while a watched node reports ERROR (a transient one gets error_grace_s to clear)
        deadline = time.monotonic() + self._error_grace
        while self.errors_now() and time.monotonic() < deadline and self._interrupt is None:
            time.sleep(0.2)
        errors = self.errors_now()
        if errors or self._interrupt is not None:
            who, what = errors[0] if errors else self._interrupt
            out.message, out.aborted_by = f"not started: {who} reports ERROR: {what}" if errors else \
                f"not started: {who}: {what}", who
            return out
        start_ns = now()
        with self._cond:
            self._fault = None
            self._armed_ns = start_ns
        try:
            return self._execute(out, eid, trajectory, design_json, start_ns, progress)
        finally:
            with self._cond:
                self._armed_ns = None

    def _abort(self, out: ExperimentOutcome, eid: str, reason: str, who: str = "") -> ExperimentOutcome:
        """Stop the bridge, then ABORT: the motion is stopped before the bag says the experiment ended."""
        stop = self.stop_bridge()
        self._event(self.get_clock().now().nanoseconds, eid, ExperimentEvent.ABORT)
        out.message = f"{reason} (bridge {stop})"
        out.aborted_by = who
        return out

    def _fault_abort(self, out, eid, s) -> ExperimentOutcome:
        return self._abort(out, eid, f"aborted: {s['who']}: {s['message']}", s["who"])

    def _execute(self, out: ExperimentOutcome, eid: str, trajectory: Path, design_json: str, start_ns: int,
                 progress) -> ExperimentOutcome:
        now = lambda: self.get_clock().now().nanoseconds  # noqa: E731
        self._event(start_ns, eid, ExperimentEvent.START, design_json)
        res = self._call(self._plan, PlanMotion.Request(mode=PlanMotion.Request.FILE, file=str(trajectory)),
                         f"{eid}: execute")
        if not res.accepted:
            self._event(now(), eid, ExperimentEvent.ABORT)
            out.message = f"the planner refused the motion: {res.message}"
            return out
        tid = res.trajectory_id
        progress(f"{eid}: executing {tid} ({res.duration_s:.1f} s)")
        s = self._wait_status(tid, ("triggered", "refused", "aborted"), 10.0 + 5.0)
        if s is not None and s["event"] == "fault":
            return self._fault_abort(out, eid, s)
        if s is None or s["event"] != "triggered":
            return self._abort(out, eid, "the Galil bridge did not start the motion" if s is None
                               else f"the Galil bridge {s['event']} it: {s.get('message', '')}", "galil_bridge")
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
        if s is not None and s["event"] == "fault":
            return self._fault_abort(out, eid, s)
        out.end_ns = max(now(), out.trigger_ns + int(res.duration_s * 1e9))
        if s is None or s["event"] != "done":
            return self._abort(out, eid, "no end of motion from the Galil bridge" if s is None
                               else f"motion aborted: {s.get('message', '')}", "galil_bridge")
        # a fault seen with the last samples (the diagnostics run up to a period behind) still aborts
        f = self.fault()
        if f is not None:
            return self._fault_abort(out, eid, {"who": f[0], "message": f[1]})
        self._event(out.end_ns, eid, ExperimentEvent.END)
        out.ok, out.message = True, "done"
        out.steps.append("executed")
        return out
