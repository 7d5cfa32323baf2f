"""The campaign loop: the paper's procedure (Testing Facility section) for every experiment of a Part B design (ROS-free).

For each experiment, in recording order (:meth:`CampaignLoop.run_experiment`): 1-3. check it (the planner's whole
safety check, ``dry_run``); 4. tare the load cell (retried while the platform settles; its data must first reach the
present); 5. the recording is armed (the recorder has subscribed to every contract topic; no watched node reports
ERROR, after ``error_grace_s`` for one to clear); START; 6. execute (the planner publishes the joint-space trajectory
and the setpoints); TRIGGER when the bridge releases the first segment (stamped when sample 0 is due); END after the
bridge reports the motion done, or ABORT on any fault (:class:`hexapod_ros.app.abort_watch.AbortWatcher`, the bridge
refusing or aborting, a planner refusal, a timeout): the bridge is stopped before the ABORT. :meth:`CampaignLoop.run`
walks a campaign: the preparations (homing, :meth:`CampaignLoop.prepare_bridge`), the experiments until one fails or
an abort is requested, and the bag closed after an abort.

The loop talks to the graph through :class:`CampaignGraph` (the rclpy side:
:class:`hexapod_ros.nodes.campaign_graph.CampaignRunner`; the unit tests: an in-memory fake).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, NamedTuple, Protocol, Sequence

from hexapod_ros.app.abort_watch import AbortWatcher
from hexapod_ros.contract import ABORT, CONTRACT_TOPICS, DIAGNOSTICS_TOPIC, END, START, TRIGGER

__all__ = ["CampaignGraph", "CampaignLoop", "CampaignResult", "ExperimentOutcome", "PlanAnswer", "RunnerError"]


class RunnerError(RuntimeError):
    """The campaign cannot go on: what failed, at which step, for which experiment."""


class PlanAnswer(NamedTuple):
    """The planner's answer to a check or an execution."""
    accepted: bool
    message: str
    trajectory_id: str = ""
    duration_s: float = 0.0


@dataclass
class ExperimentOutcome:
    experiment_id: str
    ok: bool
    message: str
    trigger_ns: int = 0
    end_ns: int = 0
    steps: list = field(default_factory=list)
    aborted_by: str = ""        # the node (or signal) whose fault aborted it, '' otherwise


@dataclass
class CampaignResult:
    """What :meth:`CampaignLoop.run` did: experiments done of ``total``; ``failed`` an experiment (or a preparation,
    ``refused``) failed; ``last_end_ns`` the END stamp of the last experiment done."""
    done: int
    total: int
    failed: bool = False
    refused: bool = False
    last_end_ns: int = 0


class CampaignGraph(Protocol):
    """The operations of the graph the loop needs. Calls that get no answer raise :class:`RunnerError`."""

    bridge: str       # the Galil bridge's node name, for messages
    recorder: str     # the recorder's node name ('' = none required)

    def now_ns(self) -> int: ...
    def check(self, trajectory: Path) -> PlanAnswer: ...           # the planner's dry run: the safety check
    def execute(self, trajectory: Path) -> PlanAnswer: ...
    def tare(self) -> tuple: ...                                   # (success, message)
    def wait_wrench_past(self, stamp_ns: int, timeout: float = 60.0) -> bool: ...
    def recorder_missing(self, timeout: float = 30.0, topics: Sequence[str] = CONTRACT_TOPICS) -> list: ...
    def publish_event(self, stamp_ns: int, experiment_id: str, kind: int, design_json: str = "") -> None: ...
    def wait_status(self, trajectory_id: str, events: tuple, timeout: float): ...
    def stop_bridge(self, timeout: float = 5.0) -> str: ...        # never raises
    def home_bridge(self) -> tuple: ...                            # (success, message)
    def close_bag(self): ...                                       # (ok, message), or None: nothing to say


class CampaignLoop:
    """The procedure of the module docstring over ``graph`` with the aborts of ``watcher``."""

    def __init__(self, graph: CampaignGraph, watcher: AbortWatcher, *, error_grace_s: float = 10.0,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep):
        self.graph, self.watcher = graph, watcher
        self.error_grace_s = float(error_grace_s)
        self._clock, self._sleep = clock, sleep

    # ---------------------------------------------------------------------------------------------- the campaign
    def run(self, experiments, report, prepare: Sequence[Callable[[], None]] = ()) -> CampaignResult:
        """Run ``experiments`` ((experiment_id, trajectory, design_json) each) after ``prepare`` (callables; a
        :class:`RunnerError` from one refuses the campaign). ``report(experiment_id, step, message)`` hears each
        step: ``start``, ``progress``, ``done``, ``aborted``, ``bag`` (the bag closed after an abort); a refusal is
        reported as ``("", "aborted", why)``. Stops at the first experiment that fails or when an abort is
        requested; the bag is then closed (:meth:`CampaignGraph.close_bag`)."""
        experiments = list(experiments)
        result = CampaignResult(0, len(experiments))
        if not experiments or self.watcher.interrupted is not None:
            return result
        try:
            for step in prepare:
                step()
        except RunnerError as exc:
            report("", "aborted", str(exc))
            result.failed = result.refused = True
            return result
        for eid, trajectory, design_json in experiments:
            if self.watcher.interrupted is not None:
                break
            report(eid, "start", "check, tare, start")
            try:
                out = self.run_experiment(eid, trajectory, design_json,
                                          progress=lambda m, e=eid: report(e, "progress", m))
            except RunnerError as exc:
                report(eid, "aborted", str(exc))
                result.failed = True
                break
            report(eid, "done" if out.ok else "aborted", out.message)
            if not out.ok:
                result.failed = True
                break
            result.done += 1
            result.last_end_ns = out.end_ns
        if result.done < result.total:
            closed = self.graph.close_bag()
            if closed is not None:
                report("", "bag", f"bag {'closed' if closed[0] else 'not closed'}: {closed[1]}")
        return result

    def prepare_bridge(self, *, fake: bool, progress=print, timeout: float = 5.0) -> None:
        """Before the first experiment: home a fake rig's bridge; refuse a real one that is not homed or latched
        (RunnerError naming the service to call). A bridge without ``homed``/``state`` values passes."""
        bridge = self.graph.bridge
        if fake:
            ok, message = self.graph.home_bridge()
            if not ok:
                raise RunnerError(f"{bridge}/home refused: {message}")
            progress(f"homed the fake rig ({bridge}/home: {message})")
            return
        deadline = self._clock() + timeout
        while self.watcher.diagnostics_of("galil_bridge") is None and self._clock() < deadline:
            self._sleep(0.1)
        d = self.watcher.diagnostics_of("galil_bridge")
        if d is None:
            progress(f"warning: no {DIAGNOSTICS_TOPIC} from the Galil bridge in {timeout:g} s: "
                     "its homed state is unknown")
            return
        _, message, values = d
        state, homed = values.get("state"), values.get("homed")
        if state in ("stopped", "error"):
            raise RunnerError(f"the Galil bridge is latched {state} ({message}): make the rig safe, then call "
                              f"{bridge}/rearm")
        if homed == "false" or state == "not_homed":
            raise RunnerError(f"the Galil bridge is not homed: call {bridge}/home")
        if homed is None:
            progress("warning: the Galil bridge does not report 'homed' (an older bridge): homing not checked")

    # -------------------------------------------------------------------------------------------- one experiment
    def run_experiment(self, eid: str, trajectory: Path, design_json: str, *, tare_timeout: float = 10.0,
                       progress=print) -> ExperimentOutcome:
        g, w = self.graph, self.watcher
        out = ExperimentOutcome(eid, False, "")
        if w.interrupted is not None:
            out.message, out.aborted_by = f"not started: {w.interrupted[0]}: {w.interrupted[1]}", w.interrupted[0]
            return out
        # 1-3. simulate and check
        chk = self._ask(eid, "check", g.check, trajectory)
        if not chk.accepted:
            out.message = f"refused by the safety check: {chk.message}"
            return out
        out.steps.append("checked")
        # 4. tare (the load cell refuses while the platform moves or settles: retry). Its data must reach the
        # present first: a simulated DAQ may run behind the wall clock.
        if not g.wait_wrench_past(g.now_ns() - int(0.3e9), timeout=120.0):
            out.message = ("not started: " + ": ".join(w.interrupted) if w.interrupted is not None else
                           "the load cell's wrench stream is not live (no samples within 0.3 s of now)")
            return out
        deadline = self._clock() + tare_timeout
        while True:
            ok, message = self._ask(eid, "tare", g.tare)
            if ok:
                break
            if self._clock() > deadline or w.interrupted is not None:
                out.message = f"tare refused: {message}"
                return out
            self._sleep(0.2)
        out.steps.append("tared")
        # 5. arm the recording (the recorder subscribed to every contract topic), START, then 6. execute
        missing = g.recorder_missing(30.0)
        if missing:
            out.message = (f"the recorder node '{g.recorder}' has not subscribed to {', '.join(missing)} after "
                           "30 s: nothing of this experiment would be recorded (is the recorder running?)")
            return out
        # no START while a watched node reports ERROR (a transient one gets error_grace_s to clear)
        deadline = self._clock() + self.error_grace_s
        while w.errors_now() and self._clock() < deadline and w.interrupted is None:
            self._sleep(0.2)
        errors = w.errors_now()
        if errors or w.interrupted is not None:
            who, what = errors[0] if errors else w.interrupted
            out.message, out.aborted_by = f"not started: {who} reports ERROR: {what}" if errors else \
                f"not started: {who}: {what}", who
            return out
        start_ns = g.now_ns()
        w.arm(start_ns)
        try:
            return self._execute(out, eid, trajectory, design_json, start_ns, progress)
        finally:
            w.disarm()

    @staticmethod
    def _ask(eid: str, what: str, call, *args):
        """``call(*args)``; its RunnerError names the experiment and the step."""
        try:
            return call(*args)
        except RunnerError as exc:
            raise RunnerError(f"{eid}: {what}: {exc}") from None

    def _abort(self, out: ExperimentOutcome, reason: str, who: str = "") -> ExperimentOutcome:
        """Stop the bridge, then ABORT: the motion is stopped before the bag says the experiment ended."""
        stop = self.graph.stop_bridge()
        self.graph.publish_event(self.graph.now_ns(), out.experiment_id, ABORT)
        out.message = f"{reason} (bridge {stop})"
        out.aborted_by = who
        return out

    def _fault_abort(self, out: ExperimentOutcome, s: dict) -> ExperimentOutcome:
        return self._abort(out, f"aborted: {s['who']}: {s['message']}", s["who"])

    def _execute(self, out: ExperimentOutcome, eid: str, trajectory: Path, design_json: str, start_ns: int,
                 progress) -> ExperimentOutcome:
        g = self.graph
        g.publish_event(start_ns, eid, START, design_json)
        res = self._ask(eid, "execute", g.execute, trajectory)
        if not res.accepted:
            g.publish_event(g.now_ns(), eid, ABORT)
            out.message = f"the planner refused the motion: {res.message}"
            return out
        tid = res.trajectory_id
        progress(f"{eid}: executing {tid} ({res.duration_s:.1f} s)")
        s = g.wait_status(tid, ("triggered", "refused", "aborted"), 10.0 + 5.0)
        if s is not None and s["event"] == "fault":
            return self._fault_abort(out, s)
        if s is None or s["event"] != "triggered":
            return self._abort(out, "the Galil bridge did not start the motion" if s is None
                               else f"the Galil bridge {s['event']} it: {s.get('message', '')}", "galil_bridge")
        out.trigger_ns = int(s["due_ns"])  # the contract: TRIGGER when the first setpoint sample is due
        g.publish_event(out.trigger_ns, eid, TRIGGER)
        late_ms = (int(s.get("stamp_ns", out.trigger_ns)) - out.trigger_ns) * 1e-6
        # a late release is a delay of this experiment's motion behind its recorded command (the contract leaves
        # it in the data, for the identification and the diagnosis): say it
        timing = ""
        if s.get("arrived_before_due_s") is not None:
            timing = (f" (the trajectory reached the bridge {s['arrived_before_due_s']:.2f} s and was checked "
                      f"{s.get('checked_before_due_s', float('nan')):.2f} s before it was due)")
        progress(f"{eid}: trigger raised {late_ms:.1f} ms after sample 0 was due{timing}")
        s = g.wait_status(tid, ("done", "aborted"), res.duration_s + 30.0)
        if s is not None and s["event"] == "fault":
            return self._fault_abort(out, s)
        out.end_ns = max(g.now_ns(), out.trigger_ns + int(res.duration_s * 1e9))
        if s is None or s["event"] != "done":
            return self._abort(out, "no end of motion from the Galil bridge" if s is None
                               else f"motion aborted: {s.get('message', '')}", "galil_bridge")
        # a fault seen with the last samples (the diagnostics run up to a period behind) still aborts
        f = self.watcher.fault()
        if f is not None:
            return self._fault_abort(out, {"who": f[0], "message": f[1]})
        g.publish_event(out.end_ns, eid, END)
        out.ok, out.message = True, "done"
        out.steps.append("executed")
        return out
