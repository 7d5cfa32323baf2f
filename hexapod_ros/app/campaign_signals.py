"""What the campaign runner hears from the graph besides its faults, with the waits on it (ROS-free): the Galil
bridge's statuses (``/galil_bridge/status``, JSON objects: ``triggered`` with ``due_ns``, ``done``, ``refused``,
``aborted``, ...) and how far the wrench stream has come (the fake DAQ may run behind the wall clock).

The waits sleep on the :class:`hexapod_ros.app.abort_watch.AbortWatcher`'s condition, so that a fault ends a wait
for a status at once.
"""
from __future__ import annotations

import time

from hexapod_ros.app.abort_watch import AbortWatcher

__all__ = ["CampaignSignals"]


class CampaignSignals:
    """The bridge's statuses in arrival order (:attr:`statuses`) and the stamp of the latest wrench sample."""

    def __init__(self, watcher: AbortWatcher, clock=time.monotonic):
        self.watcher, self._clock = watcher, clock
        self.cond = watcher.cond
        self.statuses: list = []
        self.last_wrench_ns = 0

    def on_status(self, status) -> None:
        with self.cond:
            self.statuses.append(status)
            self.cond.notify_all()
        self.watcher.on_bridge_status(status)

    def on_wrench(self, first_stamp_ns: int, n_samples: int, sample_rate: float) -> None:
        end = int(first_stamp_ns) + int((n_samples - 1) / sample_rate * 1e9)
        with self.cond:
            self.last_wrench_ns = max(self.last_wrench_ns, end)
            self.cond.notify_all()

    def wait_status(self, trajectory_id: str, events: tuple, timeout: float):
        """The bridge's first status of ``trajectory_id`` with one of ``events``; None after ``timeout``;
        ``{"event": "fault", "who", "message"}`` as soon as a fault aborts the experiment."""
        deadline = self._clock() + timeout
        while True:
            f = self.watcher.fault()
            if f is not None:
                return {"event": "fault", "who": f[0], "message": f[1]}
            with self.cond:
                for s in self.statuses:
                    if isinstance(s, dict) and s.get("trajectory_id") == trajectory_id and s.get("event") in events:
                        return s
                left = deadline - self._clock()
                if left <= 0:
                    return None
                self.cond.wait(min(left, 0.25))

    def wait_wrench_past(self, stamp_ns: int, timeout: float = 60.0) -> bool:
        """Wait until the wrench stream has samples later than ``stamp_ns``."""
        deadline = self._clock() + timeout
        with self.cond:
            while self.last_wrench_ns <= stamp_ns:
                left = deadline - self._clock()
                if left <= 0:
                    return False
                self.cond.wait(left)
        return True
