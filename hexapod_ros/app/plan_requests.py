"""The planner node's requests, without ROS: a request in, an outcome out (refused, checked, or executed).

:class:`PlanRequests` decodes a request (mode, poses, times, file, duration, dry run), refuses it while the
:class:`~hexapod_ros.app.execution_slot.ExecutionSlot` is taken (dry runs excepted), has the
:class:`~hexapod_ros.app.planning.Planner` plan and check it, takes the slot for an accepted plan that is to be
executed (sample 0 due ``start_delay_s`` after acceptance), counts the outcomes for the diagnostics, and handles the
bridge's refused/aborted status of a running plan. A bug in the planner refuses the request instead of raising.

The outcome's report (one JSON object per request on the node's ``~/report``)::

    {"source": "service" | "topic",           # where the request came from
     "mode": "TARGET" | "SEQUENCE" | "TRAJECTORY" | "FILE" | "<number>",
     "dry_run": false,
     "accepted": true,
     "message": "safe: all 12 constraints pass over 114 samples",   # the one line for the operator
     "trajectory_id": "3f2a...",              # "" when refused
     "n_samples": 114, "duration_s": 0.113, "sample_rate": 1000.0,   # 0 when refused
     "start_time_s": 1712345678.5,            # clock time sample 0 is due; null unless executed
     "first_index": 228,                      # setpoint index of sample 0; null unless executed
     "limits_digest": "ab12...",              # sha256 of the hexapod configuration the planner checks against
     "report": {...} | null}                  # SafetyReport.to_dict() (as in report_json), null if not checked

The PlanMotion response carries the same accepted, message, trajectory_id, duration_s, n_samples, and report_json =
the SafetyReport JSON alone ("" when there is none).
"""
from __future__ import annotations

import json
import math
import traceback
from dataclasses import dataclass, field
from typing import Callable

from hexapod_ros.app.execution_slot import ExecutionSlot, SetpointBlock, due_ns, setpoint_blocks
from hexapod_ros.app.planning import FILE, SEQUENCE, TARGET, TRAJECTORY, Plan, Planner

__all__ = ["PlanRequests", "Outcome", "MODE_NAMES"]

MODE_NAMES = {TARGET: "TARGET", SEQUENCE: "SEQUENCE", TRAJECTORY: "TRAJECTORY", FILE: "FILE"}


@dataclass
class Outcome:
    """What a request came to: ``out`` (the report's fields, with ``report_json`` in place of ``report``), the
    plan (None when refused before planning), and for an executed plan its sample 0's time and setpoint blocks;
    ``failure`` is the traceback of a planner bug (the request was refused)."""

    out: dict
    plan: Plan | None = None
    t0_ns: int | None = None
    blocks: list[SetpointBlock] = field(default_factory=list)
    failure: str | None = None

    @property
    def executed(self) -> bool:
        return self.t0_ns is not None

    def report_text(self) -> str:
        """The JSON object of the ``~/report`` topic (the SafetyReport as an object under ``report``)."""
        doc = {k: v for k, v in self.out.items() if k != "report_json"}
        doc["report"] = json.loads(self.out["report_json"]) if self.out["report_json"] else None
        return json.dumps(doc)


class PlanRequests:
    """See the module docstring. ``clock()`` gives the time in ns (the node's clock)."""

    def __init__(self, planner: Planner, *, clock: Callable[[], int], block_size: int = 100,
                 start_delay_s: float = 0.5, limits_digest: str = ""):
        self.planner = planner
        self.slot = ExecutionSlot()
        self.clock = clock
        self.block_size = int(block_size)
        self.start_delay_s = float(start_delay_s)
        self.limits_digest = limits_digest
        self.accepted = self.refused = self.dry_runs = 0
        self.warn = False
        self.last_message = "no request yet"

    def handle(self, source: str, mode: int, *, poses=(), times=(), file: str = "", duration_s: float = 0.0,
               dry_run: bool = False, error: str | None = None) -> Outcome:
        """Plan one request (or refuse it: ``error`` refuses it with that message)."""
        plan, failure = None, None
        busy, busy_ns = self.slot.busy(self.clock())
        if error is None and not dry_run and busy:
            error = (f"busy: trajectory {self.slot.last_id} runs for another {max(busy_ns, 0) * 1e-9:.3f} s; "
                     "send again after it ends (dry_run checks are allowed meanwhile)")
        if error is None and not (math.isfinite(duration_s) and duration_s >= 0):
            error = f"bad request: duration_s: expected a finite number >= 0 (0 = shortest), got {duration_s!r}"
        if error is None:
            try:
                plan = self.planner.plan(mode, poses=poses, times=times, file=file, duration_s=duration_s,
                                         commit=not dry_run)
            except Exception as exc:  # a bug below must refuse the request, not take the node down
                failure = traceback.format_exc()
                error = f"internal error: {type(exc).__name__}: {exc}"
        accepted = plan is not None and plan.accepted
        message = plan.message if plan is not None else error
        report = plan.report if plan is not None else None
        out = {"source": source, "mode": MODE_NAMES.get(mode, str(mode)), "dry_run": bool(dry_run),
               "accepted": accepted, "message": message,
               "trajectory_id": plan.trajectory_id if accepted else "",
               "n_samples": int(plan.times.size) if accepted else 0,
               "duration_s": float(plan.duration_s) if accepted else 0.0,
               # 1 / median interval has rounding noise (999.9999999999991): keep 12 significant digits
               "sample_rate": float(f"{plan.sample_rate:.12g}") if accepted else 0.0,
               "start_time_s": None, "first_index": None, "limits_digest": self.limits_digest,
               "report_json": report.to_json() if report is not None else ""}
        outcome = Outcome(out, plan, failure=failure)
        if accepted and not dry_run:
            t0_ns = due_ns(self.clock(), self.start_delay_s)
            first = self.slot.begin(plan.trajectory_id, plan.times, plan.poses, t0_ns)
            outcome.t0_ns, outcome.blocks = t0_ns, setpoint_blocks(plan.times, plan.poses, t0_ns, first,
                                                                   self.block_size)
            out["first_index"], out["start_time_s"] = first, t0_ns * 1e-9
        with self.slot.lock:
            if accepted:
                self.warn = False
                if dry_run:
                    self.dry_runs += 1
                else:
                    self.accepted += 1
            else:
                self.warn = True
                self.refused += 1
            self.last_message = message
        return outcome

    def bridge_status(self, text: str) -> str | None:
        """The bridge's status (JSON): a refused or aborted plan of ours frees the slot and moves the planner's
        current pose to where the platform is; returns the line to log then, else None."""
        try:
            doc = json.loads(text)
        except ValueError:
            return None
        with self.slot.lock:
            settled = self.slot.settle(doc, self.planner.datum)
            if settled is None:
                return None
            event, tid, pose, how = settled
            self.planner.current_pose = pose
            self.warn = True
            self.last_message = f"the bridge {event} {tid}: current pose from {how}"
            return self.last_message

    def diagnostics(self, now_ns: int) -> tuple[str, str, dict]:
        """(level, message, values) of the ``planner`` status: OK, or WARN after a refusal until an acceptance."""
        with self.slot.lock:
            s = self.slot
            busy = now_ns < s.busy_until_ns or bool(s.pending)
            if self.warn:
                level, message = "WARN", f"last request refused: {self.last_message}"
            else:
                level = "OK"
                message = (f"executing {s.last_id}, {(s.busy_until_ns - now_ns) * 1e-9:.3f} s left"
                           if busy else "idle")
            values = {
                "plans_accepted": self.accepted,
                "plans_refused": self.refused,
                "dry_runs_accepted": self.dry_runs,
                "busy": busy,
                "current_pose": [float(v) for v in self.planner.current_pose],
                "last_message": self.last_message,
                "last_trajectory_id": s.last_id,
                "limits_digest": self.limits_digest,
                "next_setpoint_index": s.next_index,
                "pending_setpoint_blocks": len(s.pending),
                "clearance": "on" if self.planner.table is not None else "off",
            }
        return level, message, values
