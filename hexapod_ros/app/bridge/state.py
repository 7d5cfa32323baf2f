"""The bridge's latched state machine: one lock for the queue, the worker's phase and the latch.

A stop (operator's ``~/stop``) latches STOPPED, a fault latches ERROR; either sets the :class:`StopFlag` the contour
streamer polls, flushes the queue, and makes every later :meth:`BridgeState.enter` raise :class:`Latched`, so that a
stop at any instant of the worker's pipeline (queued, checking, pre-loading, waiting for the due time, streaming)
wins: the worker checks the latch at every phase change, right before the release (the streamer's wait loop) and in
the streaming loop (the flag). Only :meth:`BridgeState.rearm` clears the latch and the flag.
"""
from __future__ import annotations

import threading
import time
from collections import OrderedDict, deque

__all__ = ["StopFlag", "Latched", "BridgeState", "PHASES", "STATES"]

PHASES = ("idle", "checking", "preloading", "streaming", "homing")
STATES = ("ready", "busy", "stopped", "error", "not_homed")


class StopFlag(threading.Event):
    """The streamer's stop flag (``ContourStreamer(stop_event=...)``, which ``run()`` never clears): only
    :meth:`reset` (a re-arm) clears it. Every :meth:`is_set` or :meth:`wait` from the worker thread counts as a sign
    of life of its loop (``last_poll``)."""

    def __init__(self):
        super().__init__()
        self.worker_ident = None
        self.last_poll = time.monotonic()

    def reset(self) -> None:
        super().clear()

    def _beat(self) -> None:
        if threading.get_ident() == self.worker_ident:
            self.last_poll = time.monotonic()

    def is_set(self) -> bool:
        self._beat()
        return super().is_set()

    def wait(self, timeout=None) -> bool:
        self._beat()
        return super().wait(timeout)


class Latched(RuntimeError):
    """The bridge is latched (stopped or in error): nothing may start or continue."""


class BridgeState:
    """Queue (bounded by ``max_queue``), phase, latch and counters, under one lock (``cond``)."""

    def __init__(self, max_queue: int = 4, remember: int = 1000):
        self.cond = threading.Condition()
        self.flag = StopFlag()
        self.max_queue = int(max_queue)
        self.queue: deque = deque()
        self.latch = None  # None, "stopped" or "error"
        self.latch_reason = ""
        self.phase = "idle"
        self.current = None  # trajectory_id in the phase
        self.detail = None  # callable -> str: how far the current phase is (e.g. the segment streamed)
        self.homed = False
        self.counters = {"done": 0, "aborted": 0, "refused": 0, "stops": 0, "errors": 0}
        self.last = "idle"
        self._seen: OrderedDict = OrderedDict()  # trajectory ids already received (a latched re-delivery)
        self._remember = int(remember)

    # ------------------------------------------------------------------------------------------------ queue
    def seen(self, tid) -> bool:
        """True if ``tid`` was received before (then ignore it); else remember it."""
        with self.cond:
            key = str(tid)
            if key in self._seen:
                return True
            self._seen[key] = None
            while len(self._seen) > self._remember:
                self._seen.popitem(last=False)
            return False

    def submit(self, item, tid: str) -> str | None:
        """Queue ``item``; None, or why it is refused (latched, queue full)."""
        with self.cond:
            if self.latch:
                return self._latched_text()
            if len(self.queue) >= self.max_queue:
                return f"queue full ({self.max_queue} trajectories waiting)"
            self.queue.append((tid, item))
            self.cond.notify_all()
            return None

    def take(self, timeout: float):
        """The next (tid, item) once the worker is idle and not latched, or None after ``timeout`` s."""
        with self.cond:
            if not (self.queue and self.phase == "idle" and not self.latch):
                self.cond.wait(timeout)
            if self.queue and self.phase == "idle" and not self.latch:
                tid, item = self.queue.popleft()
                self.phase, self.current, self.detail = "checking", tid, None
                return tid, item
            return None

    # -------------------------------------------------------------------------------------------- phases
    def _latched_text(self) -> str:
        how = "stopped" if self.latch == "stopped" else "in error"
        return f"latched {how} ({self.latch_reason}): call ~/rearm"

    def check(self) -> None:
        """Raise :class:`Latched` if latched (the worker calls it before every step that could move)."""
        with self.cond:
            if self.latch:
                raise Latched(self._latched_text())

    def enter(self, phase: str, tid=None, detail=None) -> None:
        """Move to ``phase``; :class:`Latched` (and nothing changes) if latched, except towards ``idle``."""
        with self.cond:
            if self.latch and phase != "idle":
                raise Latched(self._latched_text())
            self.phase, self.current, self.detail = phase, tid, detail
            self.cond.notify_all()

    def leave(self) -> None:
        with self.cond:
            self.phase, self.current, self.detail = "idle", None, None
            self.cond.notify_all()

    def wait_idle(self, timeout: float) -> bool:
        end = time.monotonic() + timeout
        with self.cond:
            while self.phase != "idle":
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self.cond.wait(left)
            return True

    # --------------------------------------------------------------------------------------------- latching
    def latch_now(self, kind: str, reason: str) -> dict:
        """Latch ``kind`` ("stopped" or "error") at once: set the flag, flush the queue. Returns what was active:
        ``{"phase", "trajectory_id", "detail", "dropped": [ids], "already": previous latch or None}``."""
        with self.cond:
            self.flag.set()
            already = self.latch
            if self.latch != "error":  # an error is not downgraded to a stop
                self.latch, self.latch_reason = kind, reason
            self.counters["stops" if kind == "stopped" else "errors"] += 1
            dropped = [tid for tid, _ in self.queue]
            self.queue.clear()
            detail = None
            if self.detail is not None:
                try:
                    detail = self.detail()
                except Exception:  # noqa: BLE001 - a description must not lose the stop
                    detail = None
            self.cond.notify_all()
            return {"phase": self.phase, "trajectory_id": self.current, "detail": detail, "dropped": dropped,
                    "already": already}

    def rearm(self) -> str | None:
        """Clear the latch and the flag when the worker is idle; None, or why not."""
        with self.cond:
            if not self.latch:
                return None
            if self.phase != "idle":
                return f"the worker is still {self.phase} {self.current or ''}".rstrip()
            self.latch, self.latch_reason = None, ""
            self.flag.reset()
            self.cond.notify_all()
            return None

    # ----------------------------------------------------------------------------------------------- report
    def count(self, event: str, text: str) -> None:
        with self.cond:
            if event in self.counters:
                self.counters[event] += 1
            self.last = text

    def snapshot(self) -> dict:
        with self.cond:
            if self.latch == "error":
                state = "error"
            elif self.latch == "stopped":
                state = "stopped"
            elif not self.homed:
                state = "not_homed"
            elif self.phase != "idle" or self.queue:
                state = "busy"
            else:
                state = "ready"
            return {"state": state, "phase": self.phase, "current": self.current or "",
                    "queued": [tid for tid, _ in self.queue], "latch_reason": self.latch_reason,
                    "homed": self.homed, "last": self.last, **self.counters}
