"""The planner's execution slot and its requests without ROS (app.execution_slot, app.plan_requests).

A fake clock in integer nanoseconds; the Planner runs without the clearance table to stay fast.
"""
import json

import numpy as np
import pytest

from hexapod_ros.app.execution_slot import ExecutionSlot, setpoint_blocks
from hexapod_ros.app.plan_requests import PlanRequests
from hexapod_ros.app.planning import SEQUENCE, TARGET, TRAJECTORY, Planner
from hexapod_ros.core.kinematics import Datum, inverse_kinematics

UP = [0.0, 0.0, 0.02, 0.0, 0.0, 0.0]
S = 1_000_000_000  # ns


# ------------------------------------------------------------------------------------------------- the slot alone
def test_setpoint_blocks_cut_a_plan_and_stamp_each_block_when_due():
    times = np.arange(250) / 1000.0
    poses = np.arange(250 * 6, dtype=float).reshape(250, 6)
    blocks = setpoint_blocks(times, poses, 5 * S, 40, 100)
    assert [b.first_index for b in blocks] == [40, 140, 240]
    assert [len(b.poses) for b in blocks] == [100, 100, 50]
    assert [b.due_ns for b in blocks] == [5 * S, 5 * S + 100_000_000, 5 * S + 200_000_000]
    np.testing.assert_array_equal(np.concatenate([b.poses for b in blocks]), poses)


def test_the_slot_is_taken_until_the_last_sample_is_due_and_numbers_the_stream_across_plans():
    slot = ExecutionSlot()
    assert slot.busy(0) == (False, 0)
    times = np.arange(101) / 1000.0  # 0.1 s
    assert slot.begin("a", times, np.zeros((101, 6)), 1 * S) == 0
    assert slot.busy(S) == (True, 100_000_000)
    assert slot.busy(S + 100_000_000)[0] is False  # its last sample is due: free
    assert slot.begin("b", times, np.zeros((101, 6)), 2 * S) == 101
    assert slot.next_index == 202 and slot.last_id == "b"
    assert list(slot.start_poses) == ["b"]  # only the running plan can be settled


def test_held_blocks_keep_the_slot_and_come_out_when_due_in_order():
    slot = ExecutionSlot()
    slot.queue([(10, "a"), (20, "b"), (30, "c")])
    assert slot.busy(100)[0] is True  # blocks still wait
    assert slot.pop_due(5) == []
    assert slot.pop_due(20) == ["a", "b"]
    assert slot.pop_due(1000) == ["c"] and slot.busy(1000)[0] is False


def test_feedback_keeps_the_last_sample_of_actuator_blocks_only():
    slot = ExecutionSlot()
    slot.note_feedback(["x", "y", "z", "roll", "pitch", "yaw"], [1.0] * 6)
    assert slot.feedback is None
    slot.note_feedback(["a1", "a2", "a3", "a4", "a5", "a6"], list(range(12)))
    np.testing.assert_array_equal(slot.feedback, [6, 7, 8, 9, 10, 11])
    slot.note_feedback(["a1", "a2", "a3", "a4", "a5", "a6"], [])
    np.testing.assert_array_equal(slot.feedback, [6, 7, 8, 9, 10, 11])


@pytest.fixture
def datum(hexapod):
    return Datum.of(hexapod)


def started(pose=UP):
    slot = ExecutionSlot()
    slot.begin("t1", np.arange(1000) / 1000.0, np.tile(pose, (1000, 1)), S)
    slot.queue([(S, "block")])
    return slot


def test_a_refusal_frees_the_slot_at_the_start_pose(datum):
    slot = started()
    event, tid, pose, how = slot.settle({"trajectory_id": "t1", "event": "refused"}, datum)
    assert (event, tid) == ("refused", "t1") and "start pose" in how
    np.testing.assert_array_equal(pose, UP)
    assert slot.busy(S)[0] is False and not slot.pending  # its setpoints are dropped
    assert slot.settle({"trajectory_id": "t1", "event": "refused"}, datum) is None  # settled once


def test_an_abort_puts_the_pose_at_the_forward_kinematics_of_the_lengths_at_rest(datum):
    where = np.array([0.0, 0.0, 0.01, 0.0, 0.0, 0.02])
    final = inverse_kinematics(datum, where)[0]
    slot = started()
    slot.feedback = inverse_kinematics(datum, np.zeros(6))[0]  # the final lengths win over the feedback
    _, _, pose, how = slot.settle({"trajectory_id": "t1", "event": "aborted", "final_lengths": final.tolist()},
                                  datum)
    np.testing.assert_allclose(pose, where, atol=1e-9)
    assert how.startswith("the lengths at rest after the stop")
    assert slot.busy(S)[0] is False


def test_an_abort_without_final_lengths_uses_the_feedback_else_the_start_pose(datum):
    where = np.array([0.005, 0.0, 0.0, 0.0, 0.0, 0.0])
    slot = started()
    slot.feedback = inverse_kinematics(datum, where)[0]
    _, _, pose, how = slot.settle({"trajectory_id": "t1", "event": "aborted"}, datum)
    np.testing.assert_allclose(pose, where, atol=1e-9)
    assert how.startswith("the actuator feedback")
    _, _, pose, how = started().settle({"trajectory_id": "t1", "event": "aborted"}, datum)
    np.testing.assert_array_equal(pose, UP)
    assert "no actuator feedback" in how


def test_lengths_no_pose_has_leave_the_start_pose(datum):
    _, _, pose, how = started().settle({"trajectory_id": "t1", "event": "aborted",
                                        "final_lengths": [np.nan] * 6}, datum)
    np.testing.assert_array_equal(pose, UP)
    assert "the feedback has no pose" in how


@pytest.mark.parametrize("doc", [{"trajectory_id": "t1", "event": "done"}, {"trajectory_id": "t9", "event": "aborted"},
                                 {"event": "refused"}])
def test_other_statuses_change_nothing(doc, datum):
    slot = started()
    assert slot.settle(doc, datum) is None
    assert slot.busy(S)[0] is True and slot.pending


# ------------------------------------------------------------------------------------------------- the requests
class Clock:
    def __init__(self, t=100 * S):
        self.t = t

    def __call__(self):
        return self.t


@pytest.fixture
def desk(hexapod):
    clock = Clock()
    return PlanRequests(Planner(hexapod), clock=clock, block_size=40, start_delay_s=0.25, limits_digest="d1"), clock


def test_an_accepted_request_takes_the_slot_and_is_cut_into_blocks(desk):
    req, clock = desk
    o = req.handle("service", TARGET, poses=UP)
    out = o.out
    assert out["accepted"] and o.executed, out["message"]
    n = out["n_samples"]
    assert o.t0_ns == clock.t + S // 4 and out["start_time_s"] == pytest.approx(o.t0_ns * 1e-9)
    assert out["first_index"] == 0 and out["mode"] == "TARGET" and out["limits_digest"] == "d1"
    assert sum(len(b.poses) for b in o.blocks) == n and o.blocks[1].first_index == 40
    assert req.slot.busy(clock.t)[0] and req.accepted == 1
    doc = json.loads(o.report_text())
    assert "report_json" not in doc and doc["report"]["passed"] is True and doc["source"] == "service"
    level, message, values = req.diagnostics(clock.t)
    assert level == "OK" and message.startswith(f"executing {out['trajectory_id']}")
    assert values["next_setpoint_index"] == n and values["busy"] is True and values["current_pose"] == UP


def test_busy_refuses_all_but_dry_runs_until_the_last_sample_is_due(desk):
    req, clock = desk
    first = req.handle("service", TARGET, poses=UP).out
    busy = req.handle("service", TARGET, poses=np.zeros(6)).out
    assert not busy["accepted"] and busy["message"].startswith(f"busy: trajectory {first['trajectory_id']}")
    dry = req.handle("service", TARGET, poses=np.zeros(6), dry_run=True)
    assert dry.out["accepted"] and not dry.executed and dry.out["first_index"] is None
    assert req.dry_runs == 1 and req.refused == 1
    clock.t += S // 4 + int(first["duration_s"] * 1e9) + 1
    again = req.handle("service", TARGET, poses=np.zeros(6)).out
    assert again["accepted"] and again["first_index"] == first["n_samples"]


def test_a_refusal_warns_until_the_next_acceptance(desk):
    req, clock = desk
    out = req.handle("topic", TRAJECTORY, error="bad trajectory message: channels").out
    assert not out["accepted"] and out["message"] == "bad trajectory message: channels"
    assert out["report_json"] == "" and json.loads(req.handle("topic", 7).report_text())["report"] is None
    level, message, values = req.diagnostics(clock.t)
    assert level == "WARN" and "last request refused" in message and values["plans_refused"] == 2
    assert req.handle("service", SEQUENCE, poses=UP, dry_run=True).out["accepted"]
    assert req.diagnostics(clock.t)[0] == "OK"


def test_a_bad_duration_and_a_planner_bug_are_refused(desk, monkeypatch):
    req, _ = desk
    assert "duration_s" in req.handle("service", TARGET, poses=UP, duration_s=float("nan")).out["message"]

    def boom(*a, **k):
        raise RuntimeError("kaput")

    monkeypatch.setattr(req.planner, "plan", boom)
    o = req.handle("service", TARGET, poses=UP)
    assert o.out["message"] == "internal error: RuntimeError: kaput" and "Traceback" in o.failure
    assert not req.slot.busy(0)[0]


def test_an_aborted_plan_frees_the_slot_and_moves_the_current_pose(desk, hexapod):
    req, clock = desk
    out = req.handle("service", TARGET, poses=UP).out
    where = np.array([0.0, 0.0, 0.008, 0.0, 0.0, 0.0])
    lengths = inverse_kinematics(Datum.of(hexapod), where)[0]
    assert req.bridge_status("not json") is None
    assert req.bridge_status(json.dumps({"trajectory_id": out["trajectory_id"], "event": "started"})) is None
    line = req.bridge_status(json.dumps({"trajectory_id": out["trajectory_id"], "event": "aborted",
                                         "final_lengths": lengths.tolist()}))
    assert line.startswith(f"the bridge aborted {out['trajectory_id']}: current pose from the lengths at rest")
    np.testing.assert_allclose(req.planner.current_pose, where, atol=1e-9)
    assert not req.slot.busy(clock.t)[0] and req.diagnostics(clock.t)[0] == "WARN"
    nxt = req.handle("service", TARGET, poses=np.zeros(6))
    assert nxt.out["accepted"], nxt.out["message"]
    np.testing.assert_allclose(nxt.plan.poses[0], where, atol=1e-9)  # planned from where the platform stopped
