"""The campaign runner as a node: ``hexapod-run``'s procedure, started by a service.

    ros2 run hexapod_ros runner --ros-args -p design:=/data/siso/design.json

Parameters: ``design`` (a hexapod-multisine design.json with its experiment files), ``setup_file`` ('' = the one the
design was checked with), ``experiments`` (indices; empty = all), ``home_before_run`` (call the bridge's ``~/home``
before the first experiment: fake hardware; otherwise a bridge that is not homed or is latched refuses the run),
``abort_on_saturation``, ``diagnostics_timeout_s``, ``diagnostics_period_s``. Service ``~/run`` (std_srvs/Trigger)
starts the campaign in the background (refused while one runs); ``~/progress`` (std_msgs/String JSON: experiment,
step, message) reports each step and ``/diagnostics`` the state. The recorder is a node of its own (``recorder``,
told to record ``/loadcell/saturation`` too), started before the run, as in the tank: before the first experiment
the free space at its bag (its diagnostics' ``bag``) is checked against the campaign's expected size; after an abort
(:mod:`hexapod_ros.nodes.campaign_runner`) the bag is closed through its ``~/stop``. A shutdown (SIGINT/SIGTERM) during a campaign
aborts the running experiment first.
"""
from __future__ import annotations

import json
import sys
import threading
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from std_msgs.msg import String
from std_srvs.srv import Trigger

from hexapod_ros.io.bags import SATURATION_TOPIC
from hexapod_ros.io.disk_space import DiskSpaceError, check_free_space, expected_bag_bytes, expected_streams
from hexapod_ros.nodes.common import ParameterError, declare_parameters, diagnostic_status, run_node, stream_qos
from hexapod_ros.nodes.campaign_runner import CampaignRunner, RunnerError

__all__ = ["RunnerNode", "main"]

PARAMETERS = {
    "design": ("", "hexapod-multisine design.json (its experiment_NN.npz next to it)"),
    "setup_file": ("", "set-up YAML ('' = the one in the design's safety check)"),
    "experiments": ([-1], "experiment indices to run ([-1] = all)"),
    "home_before_run": (False, "call the bridge's ~/home before the first experiment (fake hardware)"),
    "abort_on_saturation": (True, "abort an experiment on a saturated load-cell sample (else record through it)"),
    "diagnostics_timeout_s": (10.0, "s without /diagnostics from a watched node that aborts an experiment"),
    "diagnostics_period_s": (1.0, "s"),
}


def load_campaign(design: str, setup_file: str = "", experiments=None):
    """(set-up text, [(experiment_id, trajectory path, design_json text)]) of a design file; ValueError naming what
    is missing."""
    from hexapod_ros.io.design import read_design
    from hexapod_ros.io.setup import load_setup
    doc = read_design(design)
    setup_file = setup_file or (doc.get("safety") or {}).get("setup")
    if not setup_file:
        raise ValueError(f"{design}: no set-up recorded in the design; give setup_file")
    setup = load_setup(setup_file)
    exps = doc["experiments"]
    todo = []
    for i in (range(len(exps)) if not experiments or list(experiments) == [-1] else experiments):
        e = exps[int(i)]
        if not e.get("trajectory"):
            raise ValueError(f"{design}: experiment {i} has no trajectory file (it did not pass its safety check)")
        path = Path(design).parent / e["trajectory"]
        if not path.is_file():
            raise ValueError(f"{path}: missing trajectory of experiment {i}")
        todo.append((f"exp{int(i):02d}", path, json.dumps(e["design_json"])))
    return setup.text, todo


class RunnerNode(CampaignRunner):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.p = declare_parameters(self, PARAMETERS)
        if not self.p["design"]:
            raise ParameterError("parameter 'design': the campaign's design.json is required")
        try:
            self.setup_text, self.todo = load_campaign(self.p["design"], self.p["setup_file"], self.p["experiments"])
        except (ValueError, OSError, KeyError) as exc:
            raise ParameterError(f"parameter 'design': {exc}") from exc
        self._abort_on_saturation = bool(self.p["abort_on_saturation"])
        if not self.p["diagnostics_timeout_s"] > 0:
            raise ParameterError(f"parameter 'diagnostics_timeout_s': expected > 0, got "
                                 f"{self.p['diagnostics_timeout_s']}")
        self._diag_timeout = float(self.p["diagnostics_timeout_s"])
        self._lock = threading.Lock()
        self._thread = None
        self._state = {"state": "idle", "done": 0, "last": "ready"}
        self._progress_pub = self.create_publisher(String, "~/progress", stream_qos(100))
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        group = MutuallyExclusiveCallbackGroup()
        self.create_service(Trigger, "~/run", self._on_run, callback_group=group)
        self.create_timer(self.p["diagnostics_period_s"], self._diagnostics, callback_group=group)
        self.get_logger().info(f"ready: {len(self.todo)} experiment(s) of {self.p['design']}")

    def _say(self, eid: str, step: str, message: str):
        self._progress_pub.publish(String(data=json.dumps({"experiment": eid, "step": step, "message": message})))
        with self._lock:
            self._state["last"] = f"{eid}: {message}"

    def _on_run(self, request, response):
        with self._lock:
            if self._thread is not None and self._thread.is_alive():
                response.success, response.message = False, "refused: a campaign is running"
                return response
            self._thread = threading.Thread(target=self._campaign, daemon=True)
            self._state.update(state="running", done=0)
            self._thread.start()
        response.success, response.message = True, f"started: {len(self.todo)} experiment(s)"
        return response

    def _check_disk(self):
        """Free space at the recorder's bag (from its diagnostics) against the campaign's expected size."""
        d = self.diagnostics_of("recorder")
        if d is None or not d[2].get("bag"):
            self._say("", "progress", "warning: the recorder's bag is unknown (no /diagnostics): free space not "
                                      "checked")
            return
        designs = [json.loads(dj) for _, _, dj in self.todo]
        need = expected_bag_bytes(designs, expected_streams(float(designs[0]["sample_rate"])))
        try:
            check_free_space(d[2]["bag"], need)
        except DiskSpaceError as exc:
            raise RunnerError(f"not enough disk space for the bag: {exc}") from None

    def _campaign(self):
        self.publish_setup(self.setup_text)
        todo = self.todo
        try:
            self._check_disk()
            self.prepare_bridge(fake=self.p["home_before_run"], progress=lambda m: self._say("", "progress", m))
            if self.recorder_missing(5.0, (SATURATION_TOPIC,)):
                self._say("", "progress", f"warning: the recorder does not record {SATURATION_TOPIC} (its "
                                          "parameter topics): saturation would not be in the bag")
        except RunnerError as exc:
            self._say("", "aborted", str(exc))
            todo = []
        aborted = not todo
        for eid, path, dj in todo:
            self._say(eid, "start", "check, tare, start")
            try:
                out = self.run_experiment(eid, path, dj, progress=lambda m, e=eid: self._say(e, "progress", m))
            except RunnerError as exc:
                self._say(eid, "aborted", str(exc))
                aborted = True
                break
            self._say(eid, "done" if out.ok else "aborted", out.message)
            if not out.ok:
                aborted = True
                break
            with self._lock:
                self._state["done"] += 1
        if aborted and todo:
            ok, message = self.close_bag()
            self._say("", "progress", f"bag {'closed' if ok else 'not closed'}: {message}")
        with self._lock:
            ok = self._state["done"] == len(self.todo)
            self._state["state"] = "finished" if ok else "aborted"
        self._say("", "finished" if ok else "aborted", f"{self._state['done']} of {len(self.todo)} experiment(s) done")

    def destroy_node(self):
        """A shutdown during a campaign aborts the running experiment first (bridge stop, ABORT)."""
        thread = getattr(self, "_thread", None)
        if thread is not None and thread.is_alive():
            self.request_abort("shutdown", "the runner node is shutting down")
            thread.join(timeout=15.0)
        return super().destroy_node()

    def _diagnostics(self):
        with self._lock:
            st = dict(self._state)
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        level = "WARN" if st["state"] == "aborted" else "OK"
        arr.status = [diagnostic_status("runner", "campaign", level, st["last"],
                                        {"state": st["state"], "done": st["done"], "experiments": len(self.todo)})]
        self._diag_pub.publish(arr)


def main(args=None) -> int:
    return run_node(RunnerNode, args, threads=3)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
