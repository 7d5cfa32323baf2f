"""The campaign loop and its abort rules without a graph: app/campaign_loop.py over an in-memory fake of the
CampaignGraph interface, app/abort_watch.py fed by hand, app/campaign.py's loader on a written design (no DDS)."""
import json

import pytest

from hexapod_ros.app.abort_watch import ERROR_LEVEL, AbortWatcher
from hexapod_ros.app.campaign import CampaignError, load_campaign
from hexapod_ros.app.campaign_loop import CampaignLoop, PlanAnswer, RunnerError
from hexapod_ros.app.campaign_signals import CampaignSignals
from hexapod_ros.contract import ABORT, END, START, TRIGGER
from hexapod_ros.io.config import config_dir

OK, WARN = 0, 1


class Clock:
    """Monotonic seconds that move only when slept on."""

    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t

    def sleep(self, s):
        self.t += s


class FakeGraph:
    """The graph as the loop sees it: every call logged in ``calls``; ``during`` maps a bridge status event to a
    callable run when the loop waits for it (a fault injected mid-experiment)."""

    bridge, recorder = "/galil_bridge", "recorder"

    def __init__(self, watcher, clock, *, check=True, execute=True, tare_refusals=0, status=None, during=None,
                 missing=(), bag=(True, "closed")):
        self.watcher, self.clock = watcher, clock
        self.calls, self.events = [], []
        self._check, self._execute, self._refusals = check, execute, tare_refusals
        self._status = {"triggered": {"event": "triggered", "due_ns": 5_000, "stamp_ns": 5_000},
                        "done": {"event": "done"}} if status is None else status
        self._during = during or {}
        self._missing, self._bag = list(missing), bag

    def now_ns(self):
        return int(self.clock() * 1e9)

    def check(self, trajectory):
        self.calls.append("check")
        return PlanAnswer(self._check, "" if self._check else "joint 3 beyond its stroke")

    def execute(self, trajectory):
        self.calls.append("execute")
        if self._execute is None:
            raise RunnerError("no answer from /planner/plan in 30 s")
        return PlanAnswer(self._execute, "", "t1", 8.0)

    def tare(self):
        self.calls.append("tare")
        if self._refusals:
            self._refusals -= 1
            return False, "the platform moves"
        return True, "tared"

    def wait_wrench_past(self, stamp_ns, timeout=60.0):
        return True

    def recorder_missing(self, timeout=30.0, topics=()):
        return self._missing

    def publish_event(self, stamp_ns, eid, kind, design_json=""):
        self.events.append((eid, kind))
        self.calls.append(("event", kind))

    def wait_status(self, tid, events, timeout):
        for e in events:
            if e in self._during:
                self._during.pop(e)()
        f = self.watcher.fault()
        if f is not None:
            return {"event": "fault", "who": f[0], "message": f[1]}
        for e in events:
            if e in self._status:
                return self._status[e]
        return None

    def stop_bridge(self, timeout=5.0):
        self.calls.append("stop")
        return "stopped: stop requested"

    def home_bridge(self):
        self.calls.append("home")
        return True, "homed"

    def close_bag(self):
        self.calls.append("close_bag")
        return self._bag


def rig(**kw):
    clock = Clock()
    watcher = AbortWatcher(clock=clock)
    graph = FakeGraph(watcher, clock, **kw)
    return CampaignLoop(graph, watcher, clock=clock, sleep=clock.sleep), graph, watcher


EXPERIMENTS = [("exp00", "t0.npz", '{"experiment": 0}'), ("exp01", "t1.npz", '{"experiment": 1}')]


def test_a_campaign_runs_every_experiment_in_order():
    loop, g, _ = rig()
    said = []
    res = loop.run(EXPERIMENTS, lambda *a: said.append(a))
    assert (res.done, res.total, res.failed) == (2, 2, False)
    assert g.events == [("exp00", START), ("exp00", TRIGGER), ("exp00", END),
                        ("exp01", START), ("exp01", TRIGGER), ("exp01", END)]
    assert "close_bag" not in g.calls and "stop" not in g.calls
    assert [s[1] for s in said if s[1] != "progress"] == ["start", "done", "start", "done"]
    assert res.last_end_ns >= 5_000 + int(8e9)


def test_an_abort_mid_experiment_stops_the_bridge_then_aborts_and_closes_the_bag():
    loop, g, w = rig(during={"done": lambda: w.on_diagnostics("daq", ERROR_LEVEL, "acquisition stopped", {})})
    said = []
    res = loop.run(EXPERIMENTS, lambda *a: said.append(a))
    assert res.failed and res.done == 0
    assert g.events == [("exp00", START), ("exp00", TRIGGER), ("exp00", ABORT)]  # exp01 never starts
    assert g.calls[-3:] == ["stop", ("event", ABORT), "close_bag"], g.calls  # the motion stopped before ABORT
    assert g.calls.index("stop") > g.calls.index("execute")
    aborted = [s for s in said if s[1] == "aborted"]
    assert aborted == [("exp00", "aborted", "aborted: daq: ERROR: acquisition stopped (bridge stopped: stop "
                                            "requested)")]
    assert said[-1] == ("", "bag", "bag closed: closed")


def test_a_refusal_before_start_refuses_the_experiment_without_start_or_stop():
    loop, g, _ = rig(check=False)
    out = loop.run_experiment("exp00", "t0.npz", "{}", progress=lambda m: None)
    assert not out.ok and out.message == "refused by the safety check: joint 3 beyond its stroke"
    assert g.events == [] and "stop" not in g.calls and "tare" not in g.calls


def test_a_node_at_error_before_start_refuses_after_the_grace():
    loop, g, w = rig()
    loop.error_grace_s = 2.0  # (within the diagnostics timeout: the ERROR is still current when it ends)
    w.on_diagnostics("loadcell", ERROR_LEVEL, "gauge 2 open", {})
    out = loop.run_experiment("exp00", "t0.npz", "{}", progress=lambda m: None)
    assert not out.ok and out.aborted_by == "loadcell", out
    assert out.message == "not started: loadcell reports ERROR: gauge 2 open" and g.events == []


def test_the_tare_is_retried_then_refused():
    loop, g, _ = rig(tare_refusals=2)
    assert loop.run_experiment("exp00", "t0.npz", "{}", progress=lambda m: None).ok
    assert g.calls.count("tare") == 3
    loop, g, _ = rig(tare_refusals=1000)
    out = loop.run_experiment("exp00", "t0.npz", "{}", tare_timeout=1.0, progress=lambda m: None)
    assert not out.ok and out.message == "tare refused: the platform moves" and g.events == []


def test_a_planner_refusal_after_start_aborts_without_a_motion():
    loop, g, _ = rig(execute=False)
    out = loop.run_experiment("exp00", "t0.npz", "{}", progress=lambda m: None)
    assert not out.ok and out.message.startswith("the planner refused the motion")
    assert g.events == [("exp00", START), ("exp00", ABORT)]


def test_the_bridge_refusing_the_trajectory_stops_and_aborts():
    loop, g, _ = rig(status={"refused": {"event": "refused", "message": "late"}})
    out = loop.run_experiment("exp00", "t0.npz", "{}", progress=lambda m: None)
    assert not out.ok and out.aborted_by == "galil_bridge" and "refused it: late" in out.message
    assert g.events == [("exp00", START), ("exp00", ABORT)] and "stop" in g.calls


def test_a_graph_error_names_the_experiment_and_ends_the_campaign():
    loop, g, _ = rig(execute=None)
    said = []
    res = loop.run(EXPERIMENTS, lambda *a: said.append(a))
    assert res.failed and res.done == 0 and g.calls[-1] == "close_bag" and g.events[0] == ("exp00", START)
    assert ("exp00", "aborted", "exp00: execute: no answer from /planner/plan in 30 s") in said


def test_a_refused_preparation_runs_nothing():
    loop, g, w = rig()
    w.on_diagnostics("galil_bridge", OK, "not homed", {"homed": "false", "state": "not_homed"})
    said = []
    res = loop.run(EXPERIMENTS, lambda *a: said.append(a), prepare=[lambda: loop.prepare_bridge(fake=False)])
    assert res.refused and res.failed and g.events == [] and "close_bag" not in g.calls
    assert said == [("", "aborted", "the Galil bridge is not homed: call /galil_bridge/home")]


def test_an_interrupt_between_experiments_starts_no_other():
    loop, g, w = rig(during={"done": lambda: None})
    said = []

    def report(eid, step, message):
        said.append((eid, step))
        if step == "done":
            w.request_abort("SIGINT", "interrupted by the operator")
    res = loop.run(EXPERIMENTS, report)
    assert res.done == 1 and not res.failed and g.events[-1] == ("exp00", END) and len(g.events) == 3
    assert g.calls[-1] == "close_bag" and ("exp01", "start") not in said
    assert loop.run_experiment("exp01", "t1.npz", "{}").message == "not started: SIGINT: interrupted by the operator"


def test_homing_rules():
    loop, g, w = rig()
    loop.prepare_bridge(fake=True, progress=lambda m: None)
    assert g.calls == ["home"]
    w.on_diagnostics("galil_bridge", ERROR_LEVEL, "limit switch", {"homed": "true", "state": "stopped"})
    with pytest.raises(RunnerError, match="latched stopped .* call /galil_bridge/rearm"):
        loop.prepare_bridge(fake=False)
    said = []
    w.on_diagnostics("galil_bridge", OK, "ok", {})
    loop.prepare_bridge(fake=False, progress=said.append)
    assert said and "does not report 'homed'" in said[0]


# ----------------------------------------------------------------------------------------------- the abort rules
def test_the_watcher_trips_only_while_armed_and_keeps_the_first_fault():
    clock = Clock()
    trips = []
    w = AbortWatcher(clock=clock, on_trip=lambda *a: trips.append(a))
    w.on_diagnostics("daq", ERROR_LEVEL, "overflow", {})
    w.on_bridge_status({"event": "stopped", "message": "limit"})
    assert w.fault() is None and w.errors_now() == [("daq", "overflow")]
    w.on_diagnostics("camera_tracker", ERROR_LEVEL, "no board", {})  # not watched
    assert w.diagnostics_of("camera_tracker") is None
    w.arm(10)
    w.on_bridge_status({"event": "error", "message": "link lost"})
    w.on_diagnostics("daq", ERROR_LEVEL, "overflow", {})
    assert w.fault() == ("galil_bridge", "error: link lost") and trips == [("galil_bridge", "error: link lost")]
    w.disarm()
    w.arm(20)  # the next experiment starts clean
    assert w.fault() is None


def test_the_watcher_trips_on_a_silent_node_and_forgets_stale_errors():
    clock = Clock()
    w = AbortWatcher(clock=clock, diagnostics_timeout_s=10.0)
    w.on_diagnostics("recorder", ERROR_LEVEL, "write failed", {})
    w.on_diagnostics("daq", OK, "ok", {})
    clock.sleep(10.5)
    assert w.errors_now() == []  # too old to refuse a START
    w.arm(0)
    who, what = w.fault()
    assert who == "recorder" and what.startswith("no /diagnostics for 10.5 s")


def test_saturation_aborts_only_after_start_and_only_when_asked():
    w = AbortWatcher(clock=Clock())
    w.on_saturation([0.0, 1.0], 5 * 10**9, 400)
    assert w.fault() is None  # not armed
    w.arm(6 * 10**9)
    w.on_saturation([0.0, 1.0], 5 * 10**9, 400)
    assert w.fault() is None  # before START
    w.on_saturation([0.0] * 10, 7 * 10**9, 400)
    assert w.fault() is None  # nothing saturated
    w.on_saturation([1.0, 1.0, 0.0], 7 * 10**9, 500)
    assert w.fault() == ("loadcell", "saturation: 2 saturated sample(s) in the wrench block at index 500 "
                                     "(stamp 7.000 s)")
    keep = AbortWatcher(clock=Clock(), abort_on_saturation=False)
    keep.arm(0)
    keep.on_saturation([1.0], 10**9, 0)
    keep.on_diagnostics("loadcell", ERROR_LEVEL, "saturated", {"error_cause": "saturation"})
    assert keep.fault() is None and keep.errors_now() == []
    keep.on_diagnostics("loadcell", ERROR_LEVEL, "gauge open", {"error_cause": "gauge"})
    assert keep.fault() == ("loadcell", "ERROR: gauge open")


# ------------------------------------------------------------------------------------------------------ the loader
@pytest.fixture(scope="module")
def design(tmp_path_factory):
    """A two-experiment design.json whose trajectories are stand-in files (the loader only checks they exist)."""
    d = tmp_path_factory.mktemp("campaign")
    setup = str(config_dir() / "setup_dry_cylinder.yaml")
    dj = {"experiment": 0, "sample_rate": 1000.0, "ramp_in_s": 1.0, "ramp_out_s": 1.0, "periods": 2,
          "period_samples": 2000}
    exps = [{"trajectory": f"experiment_{i:02d}.npz", "design_json": dict(dj, experiment=i)} for i in range(2)]
    for e in exps:
        (d / e["trajectory"]).write_bytes(b"")
    (d / "design.json").write_text(json.dumps({"experiments": exps, "safety": {"setup": setup}}))
    return d / "design.json"


def test_the_loader_reads_the_design_its_trajectories_and_the_setup(design):
    c = load_campaign(design)
    assert [e.experiment_id for e in c.experiments] == ["exp00", "exp01"]
    assert c.experiments[1].trajectory == design.parent / "experiment_01.npz"
    assert json.loads(c.experiments[1].design_json)["experiment"] == 1
    assert c.setup_text.startswith(open(config_dir() / "setup_dry_cylinder.yaml").read()[:20])
    assert [e.experiment_id for e in load_campaign(design, experiments="1").experiments] == ["exp01"]
    assert [e.experiment_id for e in load_campaign(design, experiments=[-1]).experiments] == ["exp00", "exp01"]
    assert c.expected_bag_bytes() > c.expected_bag_bytes() - 1 > 0


@pytest.mark.parametrize("kw, match", [(dict(experiments="7"), r"--experiments: \[7\] not in"),
                                       (dict(experiments="a"), "expected indices like 0,1"),
                                       (dict(experiments=[5], experiments_option="experiments"),
                                        r"^experiments: \[5\]")])
def test_the_loader_names_what_is_wrong(design, kw, match):
    with pytest.raises(CampaignError, match=match):
        load_campaign(design, **kw)


def test_the_loader_refuses_a_missing_trajectory_or_setup(design, tmp_path):
    doc = json.loads(design.read_text())
    doc["experiments"][1]["trajectory"] = "gone.npz"
    (tmp_path / "design.json").write_text(json.dumps(doc))
    (tmp_path / "experiment_00.npz").write_bytes(b"")
    with pytest.raises(CampaignError, match="gone.npz: missing trajectory of experiment 1"):
        load_campaign(tmp_path / "design.json")
    assert len(load_campaign(tmp_path / "design.json", experiments="0").experiments) == 1
    del doc["safety"]
    (tmp_path / "design.json").write_text(json.dumps(doc))
    with pytest.raises(CampaignError, match="no set-up recorded in the design; give setup_file"):
        load_campaign(tmp_path / "design.json", setup_option="setup_file")


def test_the_signals_wait_for_a_status_and_end_at_a_fault():
    w = AbortWatcher(clock=Clock())
    sig = CampaignSignals(w)
    sig.on_status({"event": "triggered", "trajectory_id": "t1", "due_ns": 5})
    assert sig.wait_status("t1", ("triggered",), 1.0)["due_ns"] == 5
    assert sig.wait_status("t2", ("triggered",), 0.05) is None
    w.arm(0)
    sig.on_status({"event": "stopped", "trajectory_id": "t1", "message": "limit switch"})
    assert sig.wait_status("t1", ("done",), 5.0) == {"event": "fault", "who": "galil_bridge",
                                                     "message": "stopped: limit switch"}
    sig.on_wrench(10**9, 100, 2000.0)
    assert sig.last_wrench_ns == 10**9 + int(99 / 2000.0 * 1e9)
    assert sig.wait_wrench_past(10**9, 0.01) and not sig.wait_wrench_past(2 * 10**9, 0.01)
