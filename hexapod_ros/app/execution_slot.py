"""The planner's execution slot: one accepted plan runs at a time, and an abort puts the pose where the platform is.

An :class:`ExecutionSlot` is taken by :meth:`~ExecutionSlot.begin` when a plan is executed and stays taken until the
plan's last sample is due (or until the bridge says it refused or aborted that plan, :meth:`~ExecutionSlot.settle`).
It numbers the setpoint stream (``first_index`` counts samples since the stream started, across plans), cuts a plan's
motion-datum poses into setpoint blocks (:func:`setpoint_blocks`), holds the blocks waiting for their time
(:meth:`~ExecutionSlot.queue`, :meth:`~ExecutionSlot.pop_due`), and keeps the start pose of the running plan and the
bridge's last actuator lengths for the recovery after an abort: the platform is then at the forward kinematics
(eq. 5 solved for the pose) of the lengths the bridge read at rest after the stop, else of the last feedback, else
(and after a refusal, when nothing moved) at the plan's start pose. Times are integer nanoseconds of one clock.
No rclpy: the planner node feeds it.
"""
from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass

import numpy as np

from hexapod_ros.contract import ACTUATOR_CHANNELS
from hexapod_ros.core.kinematics import Datum, KinematicsError, forward_kinematics

__all__ = ["ExecutionSlot", "SetpointBlock", "setpoint_blocks", "due_ns"]


def due_ns(t0_ns: int, seconds: float) -> int:
    """The clock time (ns) of a sample ``seconds`` after sample 0, due at ``t0_ns``, rounded to the nanosecond."""
    return int(t0_ns) + int(round(float(seconds) * 1e9))


@dataclass
class SetpointBlock:
    """A run of a plan's setpoint samples: the first one due at ``due_ns``, numbered ``first_index``."""

    due_ns: int
    first_index: int
    poses: np.ndarray  # (n, 6) motion-datum poses, x y z roll pitch yaw


def setpoint_blocks(times, poses, t0_ns: int, first_index: int, block_size: int) -> list[SetpointBlock]:
    """``poses`` (N, 6) sampled at ``times`` (s from sample 0, due at ``t0_ns``) as blocks of ``block_size``."""
    return [SetpointBlock(due_ns(t0_ns, times[k]), first_index + k, poses[k:k + block_size])
            for k in range(0, len(times), block_size)]


class ExecutionSlot:
    """The running plan (see the module docstring). :attr:`lock` guards every field; each method takes it."""

    def __init__(self):
        self.lock = threading.RLock()
        self.busy_until_ns = 0  # the time the last sample of the running plan is due
        self.next_index = 0  # first_index of the next setpoint sample
        self.last_id = ""  # the trajectory_id of the last plan executed
        self.pending: deque = deque()  # (due_ns, item) waiting for their time
        self.start_poses: dict = {}  # trajectory_id -> the pose its plan started from (the running plan's only)
        self.feedback: np.ndarray | None = None  # the bridge's last actuator lengths (6,)

    # ------------------------------------------------------------------------------------------------- state
    def busy(self, now_ns: int) -> tuple[bool, int]:
        """(taken, ns until the running plan's last sample is due): taken while that is ahead or blocks wait."""
        with self.lock:
            left = self.busy_until_ns - now_ns
            return left > 0 or bool(self.pending), left

    def begin(self, trajectory_id: str, times, poses, t0_ns: int) -> int:
        """Take the slot for a plan whose sample 0 is due at ``t0_ns``; returns its setpoint index of sample 0."""
        with self.lock:
            first = self.next_index
            self.next_index += len(times)
            self.last_id = trajectory_id
            self.start_poses = {trajectory_id: np.asarray(poses[0], dtype=float).copy()}
            self.busy_until_ns = due_ns(t0_ns, times[-1])
            return first

    def queue(self, items) -> None:
        """Hold ``(due_ns, item)`` pairs, in time order, until :meth:`pop_due` hands them out."""
        with self.lock:
            self.pending.extend(items)

    def pop_due(self, now_ns: int) -> list:
        """The held items due by ``now_ns``, in order."""
        out = []
        with self.lock:
            while self.pending and self.pending[0][0] <= now_ns:
                out.append(self.pending.popleft()[1])
        return out

    def note_feedback(self, channels, data) -> None:
        """Keep the last sample of an actuator-feedback block (channels ``a1`` .. ``a6``, row-major data)."""
        n = len(data) // 6
        if n and list(channels) == list(ACTUATOR_CHANNELS):
            self.feedback = np.asarray(data[(n - 1) * 6:n * 6], dtype=float)

    # ---------------------------------------------------------------------------------------------- recovery
    def settle(self, doc: dict, datum: Datum):
        """The bridge's status ``doc`` for a plan: on ``refused`` or ``aborted`` of a plan started here, free the
        slot if it is the running one (its held blocks are dropped) and return ``(event, trajectory_id, pose,
        how)``: where the platform is and how that is known. None for any other status."""
        tid, event = doc.get("trajectory_id"), doc.get("event")
        with self.lock:
            if event not in ("refused", "aborted") or tid not in self.start_poses:
                return None
            start = self.start_poses.pop(tid)
            feedback = self.feedback
        pose, how = start, "its start pose (nothing moved)"
        if event == "aborted":
            final = doc.get("final_lengths")
            lengths = np.asarray(final, dtype=float) if final is not None and len(final) == 6 else feedback
            if lengths is None:
                how = "its start pose (no actuator feedback seen: the next plan is checked against it by the bridge)"
            else:
                try:
                    pose = forward_kinematics(datum, lengths[None], initial=start[None])[0]
                    how = ("the lengths at rest after the stop" if final is not None else "the actuator feedback") + \
                        " (forward kinematics)"
                except KinematicsError as exc:
                    how = f"its start pose (the feedback has no pose: {exc})"
        with self.lock:
            if tid == self.last_id:
                self.busy_until_ns = 0
                self.pending.clear()  # the rest of its setpoints will not be executed
        return event, tid, np.asarray(pose, dtype=float).copy(), how
