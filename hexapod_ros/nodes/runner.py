"""The campaign runner as a node: ``hexapod-run``'s procedure, started by a service.

    ros2 run hexapod_ros runner --ros-args -p design:=/data/siso/design.json

The campaign is loaded at start (:func:`hexapod_ros.app.campaign.load_campaign`) and walked by
:class:`hexapod_ros.app.campaign_loop.CampaignLoop` over :class:`hexapod_ros.nodes.campaign_graph.CampaignRunner`.
Service ``~/run`` (std_srvs/Trigger) starts the campaign in the background (refused while one runs); ``~/progress``
(std_msgs/String JSON: experiment, step, message) reports each step and ``/diagnostics`` the state. The recorder is a
node of its own (``recorder``, told to record ``/loadcell/saturation`` too), started before the run, as in the tank:
before the first experiment the free space at its bag (its diagnostics' ``bag``) is checked against the campaign's
expected size; after an abort the bag is closed through its ``~/stop``. A shutdown (SIGINT/SIGTERM) during a
campaign aborts the running experiment first.
"""
from __future__ import annotations

import json
import sys
import threading

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from std_msgs.msg import String
from std_srvs.srv import Trigger

from hexapod_ros.app.campaign import load_campaign
from hexapod_ros.app.campaign_loop import RunnerError
from hexapod_ros.contract import DIAGNOSTICS_TOPIC, EVENTS, SATURATION_TOPIC
from hexapod_ros.io.disk_space import DiskSpaceError
from hexapod_ros.nodes.campaign_graph import CampaignRunner
from hexapod_ros.nodes.common import Diagnostics, ParameterError, declare_parameters, qos, run_node

__all__ = ["RunnerNode", "main", "PARAMETERS"]

PARAMETERS = {
    "design": ("", "hexapod-multisine design.json (its experiment_NN.npz next to it)"),
    "setup_file": ("", "set-up YAML ('' = the one in the design's safety check)"),
    "experiments": ([-1], "experiment indices to run ([-1] = all)"),
    "home_before_run": (False, "call the bridge's ~/home before the first experiment (fake hardware)"),
    "abort_on_saturation": (True, "abort an experiment on a saturated load-cell sample (else record through it)"),
    "diagnostics_timeout_s": (10.0, f"s without {DIAGNOSTICS_TOPIC} from a watched node that aborts an experiment"),
    "diagnostics_period_s": (1.0, "s"),
}


class RunnerNode(CampaignRunner):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.p = declare_parameters(self, PARAMETERS)
        if not self.p["design"]:
            raise ParameterError("parameter 'design': the campaign's design.json is required")
        try:
            self.campaign = load_campaign(self.p["design"], self.p["setup_file"], self.p["experiments"],
                                          setup_option="setup_file", experiments_option="experiments")
        except (ValueError, OSError, KeyError) as exc:
            raise ParameterError(f"parameter 'design': {exc}") from exc
        self.todo = list(self.campaign.experiments)
        if not self.p["diagnostics_timeout_s"] > 0:
            raise ParameterError(f"parameter 'diagnostics_timeout_s': expected > 0, got "
                                 f"{self.p['diagnostics_timeout_s']}")
        self.watcher.abort_on_saturation = bool(self.p["abort_on_saturation"])
        self.watcher.timeout_s = float(self.p["diagnostics_timeout_s"])
        self._lock = threading.Lock()
        self._thread = None
        self._state = {"state": "idle", "done": 0, "last": "ready"}
        self._progress_pub = self.create_publisher(String, "~/progress", qos(EVENTS))
        self._diag = Diagnostics(self, "runner", "campaign")
        group = MutuallyExclusiveCallbackGroup()
        self.create_service(Trigger, "~/run", self._on_run, callback_group=group)
        self.create_timer(self.p["diagnostics_period_s"], self._diagnostics, callback_group=group)
        self.get_logger().info(f"ready: {len(self.todo)} experiment(s) of {self.p['design']}")

    def _say(self, eid: str, step: str, message: str):
        """One ``~/progress`` message (the loop's ``bag`` step is reported as ``progress``)."""
        step = "progress" if step == "bag" else step
        self._progress_pub.publish(String(data=json.dumps({"experiment": eid, "step": step, "message": message})))
        with self._lock:
            self._state["last"] = f"{eid}: {message}"
            if step == "done":
                self._state["done"] += 1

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
        d = self.watcher.diagnostics_of("recorder")
        if d is None or not d[2].get("bag"):
            self._say("", "progress",
                      f"warning: the recorder's bag is unknown (no {DIAGNOSTICS_TOPIC}): free space not checked")
            return
        try:
            self.campaign.check_free_space(d[2]["bag"])
        except DiskSpaceError as exc:
            raise RunnerError(f"not enough disk space for the bag: {exc}") from None

    def _check_saturation_recorded(self):
        if self.recorder_missing(5.0, (SATURATION_TOPIC,)):
            self._say("", "progress", f"warning: the recorder does not record {SATURATION_TOPIC} (its "
                                      "parameter topics): saturation would not be in the bag")

    def _campaign(self):
        self.publish_setup(self.campaign.setup_text)
        home = lambda: self.loop.prepare_bridge(fake=self.p["home_before_run"],  # noqa: E731
                                                progress=lambda m: self._say("", "progress", m))
        self.loop.run(self.todo, self._say, prepare=(self._check_disk, home, self._check_saturation_recorded))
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
        self._diag.publish("WARN" if st["state"] == "aborted" else "OK", st["last"],
                           {"state": st["state"], "done": st["done"], "experiments": len(self.todo)})


def main(args=None) -> int:
    return run_node(RunnerNode, args, threads=3)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
