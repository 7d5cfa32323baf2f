"""A campaign run by action (the runner node's ``~/run_campaign``, :mod:`hexapod_ros.nodes.actions`), ROS-free: the
goal's fields over the node's parameters (:func:`goal_options`), the campaign loop's reports as feedback with the
share done, and the result (:class:`CampaignProgress`).
"""
from __future__ import annotations

from hexapod_ros.app.campaign_loop import CampaignResult

__all__ = ["FROM_PARAMETER", "goal_options", "CampaignProgress"]

#: a goal's int8 switch (home_before_run, abort_on_saturation) that leaves the node's parameter in force
FROM_PARAMETER = -1
SWITCHES = ("home_before_run", "abort_on_saturation")


def goal_options(goal: dict, params: dict) -> dict:
    """The campaign a goal asks for: ``design``, ``setup_file``, ``experiments``, the two switches, and ``reload``
    (False: the node's own campaign, loaded at start, as ``~/run`` runs it). A goal's '' / [] / -1 leaves the node's
    parameter in force; a goal naming a design of its own takes that design's set-up unless it names one. Raises
    ValueError naming the field."""
    design = str(goal.get("design") or "")
    setup_file = str(goal.get("setup_file") or "")
    experiments = [int(i) for i in (goal.get("experiments") or [])]
    out = {"reload": bool(design or setup_file or experiments),
           "design": design or params["design"],
           "setup_file": setup_file if design else (setup_file or params["setup_file"]),
           "experiments": experiments or [int(i) for i in params["experiments"]]}
    for key in SWITCHES:
        v = int(goal.get(key, FROM_PARAMETER))
        if v not in (FROM_PARAMETER, 0, 1):
            raise ValueError(f"goal {key}: expected 1, 0 or {FROM_PARAMETER} (the node's parameter), got {v}")
        out[key] = bool(params[key]) if v == FROM_PARAMETER else bool(v)
    return out


class CampaignProgress:
    """The reports of :meth:`hexapod_ros.app.campaign_loop.CampaignLoop.run` for a campaign of ``total``
    experiments: :meth:`report` gives the feedback, :meth:`result` the action's result fields."""

    def __init__(self, total: int):
        self.total = int(total)
        self.done_ids: list = []
        self.aborted = ""   # the last ``aborted`` report (what stopped the campaign)

    @property
    def fraction(self) -> float:
        return len(self.done_ids) / self.total if self.total else 1.0

    def report(self, experiment_id: str, step: str, message: str) -> tuple:
        """(experiment_id, step, message, fraction) of one report (the loop's ``bag`` step is ``progress``)."""
        step = "progress" if step == "bag" else step
        if step == "done" and experiment_id:
            self.done_ids.append(experiment_id)
        elif step == "aborted" and experiment_id:
            self.aborted = f"{experiment_id}: {message}"
        elif step == "aborted" and not self.aborted:
            self.aborted = message
        return experiment_id, step, message, float(self.fraction)

    def result(self, run: CampaignResult | None, cancelled: bool, bag: str = "") -> dict:
        """The result's fields: success when every experiment was done and nothing was cancelled."""
        done = len(self.done_ids)
        success = run is not None and not run.failed and done == self.total and not cancelled
        counted = f"{done} of {self.total} experiment(s) done"
        if success:
            message = counted
        else:
            message = ("cancelled: " if cancelled else "") + counted + (f"; {self.aborted}" if self.aborted else "")
        return {"success": success, "cancelled": bool(cancelled), "message": message, "bag": bag or "",
                "experiments_done": done, "experiments_total": self.total, "experiment_ids": list(self.done_ids)}
