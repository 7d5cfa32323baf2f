"""Which faults abort a running experiment: the campaign runner's watch (ROS-free).

From START to END (:meth:`AbortWatcher.arm` .. :meth:`AbortWatcher.disarm`) the first of these trips the abort, and
the trip names the node and what it said: an ERROR on ``/diagnostics`` from a watched status (:data:`WATCHED`: the
Galil bridge, the DAQ, the load cell, the recorder), a watched node that published before and has been silent for
``diagnostics_timeout_s``, a saturated sample on ``/loadcell/saturation`` stamped at or after START (unless
``abort_on_saturation`` is off: then the load cell's ERROR for saturation alone is tolerated too, the flags are in the
bag), the bridge's ``stopped``/``error`` status, or :meth:`AbortWatcher.request_abort` (a signal or an operator,
which also keeps any further experiment from starting). Outside an experiment nothing trips, but
:meth:`AbortWatcher.errors_now` tells which watched nodes report ERROR now (the runner refuses START then).

The watcher holds :attr:`AbortWatcher.cond`, the one condition the runner's waits sleep on: every trip notifies it.
"""
from __future__ import annotations

import threading
import time
from hexapod_ros.contract import DIAGNOSTICS_TOPIC

__all__ = ["AbortWatcher", "WATCHED", "ERROR_LEVEL"]

#: the /diagnostics statuses whose ERROR aborts a running experiment
WATCHED = ("galil_bridge", "daq", "loadcell", "recorder")
#: diagnostic_msgs/DiagnosticStatus.ERROR
ERROR_LEVEL = 2


class AbortWatcher:
    """The abort rules of the module docstring; ``clock`` gives monotonic seconds, ``on_trip(who, message)`` is
    called once per experiment, for its first fault."""

    def __init__(self, watch=WATCHED, *, abort_on_saturation: bool = True, diagnostics_timeout_s: float = 10.0,
                 clock=time.monotonic, on_trip=None):
        self.watch = tuple(watch)
        self.abort_on_saturation = bool(abort_on_saturation)
        self.timeout_s = float(diagnostics_timeout_s)
        self.cond = threading.Condition()
        self.armed_ns = None         # START stamp of the running experiment (None: none runs)
        self._clock = clock
        self._on_trip = on_trip
        self._diag: dict = {}        # status name -> (level, message, values, clock time received)
        self._fault = None           # (who, message): the first fault since START (or a requested abort)
        self._interrupt = None       # (who, message) of request_abort: no further experiment starts

    # --------------------------------------------------------------------------------------------- the experiment
    def arm(self, start_ns: int) -> None:
        """START: from now on a fault trips (a fault of a previous experiment is forgotten)."""
        with self.cond:
            self._fault = None
            self.armed_ns = int(start_ns)

    def disarm(self) -> None:
        with self.cond:
            self.armed_ns = None

    def trip(self, who: str, message: str) -> None:
        with self.cond:
            if self._fault is None:
                self._fault = (who, message)
                if self._on_trip is not None:
                    self._on_trip(who, message)
            self.cond.notify_all()

    def request_abort(self, who: str, message: str) -> None:
        """Abort the running experiment (if any) and start no other: for a signal or an operator."""
        with self.cond:
            self._interrupt = self._interrupt or (who, message)
        self.trip(who, message)

    def clear_interrupt(self) -> None:
        """Forget a requested abort (a cancelled campaign), so that the next campaign may start."""
        with self.cond:
            self._interrupt = None

    @property
    def interrupted(self):
        """(who, message) of a requested abort, or None."""
        return self._interrupt

    def fault(self):
        """(who, message) of the fault that aborts the running experiment, or None."""
        self.check_silent()
        with self.cond:
            return self._fault

    # ------------------------------------------------------------------------------------------------- the inputs
    def on_diagnostics(self, name: str, level: int, message: str, values: dict) -> None:
        """One /diagnostics status (``level`` as an int); statuses not watched are ignored."""
        if name not in self.watch:
            return
        with self.cond:
            self._diag[name] = (int(level), message, dict(values), self._clock())
            armed = self.armed_ns is not None
        if armed and level == ERROR_LEVEL and not self.tolerated(name, values):
            self.trip(name, f"ERROR: {message}")

    def tolerated(self, name: str, values: dict) -> bool:
        """A load cell's ERROR for saturation alone, when saturation does not abort (it is in the bag)."""
        return not self.abort_on_saturation and name == "loadcell" and values.get("error_cause") == "saturation"

    def on_saturation(self, flags, stamp_ns: int, first_index: int) -> None:
        """One /loadcell/saturation block: its per-sample flags, the stamp of its first sample, its first_index."""
        armed = self.armed_ns
        if not self.abort_on_saturation or armed is None:
            return
        n = sum(1 for v in flags if v > 0.5)
        if n and stamp_ns >= armed:
            self.trip("loadcell", f"saturation: {n} saturated sample(s) in the wrench block at index {first_index} "
                                  f"(stamp {stamp_ns * 1e-9:.3f} s)")

    def on_bridge_status(self, status) -> None:
        """One status of the Galil bridge (its JSON object): ``stopped`` or ``error`` trips."""
        if self.armed_ns is not None and isinstance(status, dict) and status.get("event") in ("stopped", "error"):
            self.trip("galil_bridge", f"{status['event']}: {status.get('message', '')}")

    def check_silent(self) -> None:
        """Trip when a watched node seen before has published no /diagnostics for ``diagnostics_timeout_s``."""
        now = self._clock()
        with self.cond:
            if self.armed_ns is None:
                return
            silent = [(n, now - d[3]) for n, d in self._diag.items() if now - d[3] > self.timeout_s]
        for name, age in silent:
            self.trip(name, f"no {DIAGNOSTICS_TOPIC} for {age:.1f} s (the node died or hangs?)")

    # ----------------------------------------------------------------------------------------------- the state
    def errors_now(self) -> list:
        """[(name, message)] of the watched nodes whose last /diagnostics (within the timeout) is ERROR."""
        now = self._clock()
        with self.cond:
            return [(n, d[1]) for n, d in self._diag.items()
                    if d[0] == ERROR_LEVEL and now - d[3] <= self.timeout_s and not self.tolerated(n, d[2])]

    def diagnostics_of(self, name: str):
        """(level, message, values) of the last /diagnostics status ``name``, or None."""
        with self.cond:
            d = self._diag.get(name)
        return None if d is None else d[:3]
