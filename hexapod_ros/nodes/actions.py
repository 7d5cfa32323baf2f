"""The action servers of the runner and the sysid node: the rclpy glue over their work.

:class:`CampaignAction`: the runner's ``~/run_campaign`` (hexapod_msgs/action/RunCampaign). A goal is accepted only
when no campaign runs (:meth:`hexapod_ros.nodes.runner.RunnerNode.claim`; ``~/run`` and the action share it); its
fields over the node's parameters are :func:`hexapod_ros.app.campaign_progress.goal_options`; feedback is each step of
the campaign loop with the share done. A cancel is accepted at any time and requests the abort a shutdown or Ctrl-C
does (:meth:`hexapod_ros.nodes.campaign_graph.CampaignRunner.request_abort`): the bridge is stopped, ABORT published
(and so recorded), the bag closed; the result says cancelled.

:class:`IdentifyAction`: the sysid node's ``~/identify_bag`` (hexapod_msgs/action/Identify; the service
``~/identify`` stays): feedback per stage of :class:`hexapod_ros.app.sysid_job.SysidJob`, a cancel stops it at its
next stage.
"""
from __future__ import annotations

from hexapod_msgs.action import Identify, RunCampaign
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup

from hexapod_ros.app.campaign_progress import SWITCHES, CampaignProgress, goal_options
from hexapod_ros.app.sysid_job import JobCancelled
from hexapod_ros.contract import IDENTIFY_ACTION, RUN_CAMPAIGN_ACTION

__all__ = ["CampaignAction", "IdentifyAction", "RUN_CAMPAIGN_ACTION", "IDENTIFY_ACTION"]


def _finish(handle, cancelled: bool, ok: bool) -> None:
    """The goal's end state (a node being destroyed may have taken the server with it: nothing to tell then)."""
    try:
        if cancelled and handle.is_cancel_requested:
            handle.canceled()
        elif ok:
            handle.succeed()
        else:
            handle.abort()
    except Exception:  # noqa: BLE001 - rclpy raises its RCLError/InvalidHandle when the server is gone
        pass


class CampaignAction:
    """``~/run_campaign`` on a :class:`hexapod_ros.nodes.runner.RunnerNode`."""

    def __init__(self, node):
        self.node = node
        self.server = ActionServer(node, RunCampaign, RUN_CAMPAIGN_ACTION, execute_callback=self._execute,
                                   goal_callback=self._on_goal, cancel_callback=self._on_cancel,
                                   callback_group=MutuallyExclusiveCallbackGroup())

    def _on_goal(self, goal) -> GoalResponse:
        if self.node.claim():
            return GoalResponse.ACCEPT
        self.node.get_logger().warning("run_campaign goal rejected: a campaign is running")
        return GoalResponse.REJECT

    def _on_cancel(self, handle) -> CancelResponse:
        self.node.get_logger().warning("run_campaign goal cancelled: aborting the campaign")
        self.node.request_abort("cancel", "the run_campaign goal was cancelled")
        return CancelResponse.ACCEPT

    def _execute(self, handle):
        g = handle.request
        fields = {"design": g.design, "setup_file": g.setup_file, "experiments": list(g.experiments),
                  **{k: getattr(g, k) for k in SWITCHES}}
        try:
            opts = goal_options(fields, self.node.p)
            campaign, todo = self.node.campaign_for(opts)
        except (ValueError, OSError, KeyError) as exc:
            self.node.release()
            _finish(handle, False, False)
            return RunCampaign.Result(success=False, message=f"goal refused: {exc}")
        progress = CampaignProgress(len(todo))

        def feedback(eid, step, message):
            e, s, m, f = progress.report(eid, step, message)
            handle.publish_feedback(RunCampaign.Feedback(experiment_id=e, step=s, message=m, fraction=f))
        run = self.node.run_campaign(campaign, todo, feedback, home=opts["home_before_run"],
                                     abort_on_saturation=opts["abort_on_saturation"])
        r = progress.result(run, handle.is_cancel_requested, self.node.recorder_bag())
        _finish(handle, r["cancelled"], r["success"])
        return RunCampaign.Result(**r)


class IdentifyAction:
    """``~/identify_bag`` on a :class:`hexapod_ros.nodes.sysid.SysidNode` (its ``run(bag, out_dir, delay, stage)``)."""

    def __init__(self, node):
        self.node = node
        self.server = ActionServer(node, Identify, IDENTIFY_ACTION, execute_callback=self._execute,
                                   cancel_callback=lambda handle: CancelResponse.ACCEPT,
                                   callback_group=MutuallyExclusiveCallbackGroup())

    def _execute(self, handle):
        g, p = handle.request, self.node.p

        def stage(name: str, fraction: float):
            if handle.is_cancel_requested:
                raise JobCancelled(name)
            handle.publish_feedback(Identify.Feedback(stage=name, fraction=float(fraction)))
        r = self.node.run(g.bag or p["bag"], g.out_dir or p["out_dir"], g.delay or p["delay"], stage=stage)
        if r.ok:
            handle.publish_feedback(Identify.Feedback(stage="done", fraction=1.0))
        _finish(handle, r.cancelled, r.ok)
        return Identify.Result(success=r.ok, cancelled=r.cancelled, message=r.message, result_json=r.text,
                               out_dir=r.out)
