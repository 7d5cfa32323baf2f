"""The lifecycle of a driver node without ROS, as ros2_control runs its hardware: unconfigured -(configure)->
inactive -(activate)-> active, back with deactivate and cleanup, and shutdown from any state.

:class:`DriverLifecycle` keeps the state and runs the driver's hook of each transition: ``configure`` reads and
checks the parameters and connects to the device, ``activate`` arms it, ``deactivate`` stops and disarms it,
``cleanup`` releases it. A hook that raises leaves the state where it was, logs one line (never a traceback) and
the transition returns False; a failed configure releases what it had opened (the cleanup hook). The node maps
True / False to the lifecycle's SUCCESS / FAILURE, guards its data by :attr:`DriverLifecycle.active` and reports
:meth:`DriverLifecycle.diagnostics`.
"""
from __future__ import annotations

import math
import threading
from typing import Callable, Mapping

__all__ = ["DriverLifecycle", "DriverError", "safe_period", "UNCONFIGURED", "INACTIVE", "ACTIVE", "FINALIZED"]

UNCONFIGURED, INACTIVE, ACTIVE, FINALIZED = "unconfigured", "inactive", "active", "finalized"
#: transition: (the states it starts from, the state it ends in)
TRANSITIONS = {"configure": ((UNCONFIGURED,), INACTIVE), "activate": ((INACTIVE,), ACTIVE),
               "deactivate": ((ACTIVE,), INACTIVE), "cleanup": ((INACTIVE,), UNCONFIGURED)}
#: exceptions whose text is the reason as it stands (a bad parameter, an unreachable device); others get their type
EXPECTED = (ValueError, OSError, RuntimeError)


class DriverError(RuntimeError):
    """A transition the device refuses (e.g. an activate that cannot re-arm it): the message says why."""


def safe_period(value: float, default: float = 1.0, most: float = 3600.0) -> float:
    """``value`` when it is a usable timer period (finite, > 0, <= ``most`` s), else ``default``: the diagnostics of
    a node that is not configured yet (its configure checks the parameter itself)."""
    return float(value) if isinstance(value, (int, float)) and math.isfinite(value) and 0 < value <= most \
        else default


class DriverLifecycle:
    """The state of driver ``name`` and its transitions (see the module docstring). ``hooks`` maps a transition
    (``configure``, ``activate``, ``deactivate``, ``cleanup``) to a callable without arguments; ``error(text)``
    receives the one line of a failed transition, ``warn(text)`` that of a refused one, ``info`` what :meth:`log`
    passes on (a node's logger methods: one call site per severity, as rclpy wants)."""

    def __init__(self, name: str, hooks: Mapping[str, Callable[[], object]],
                 error: Callable[[str], None] | None = None, warn: Callable[[str], None] | None = None,
                 info: Callable[[str], None] | None = None):
        unknown = set(hooks) - set(TRANSITIONS)
        if unknown:
            raise ValueError(f"DriverLifecycle: unknown transition(s) {sorted(unknown)}")
        self.name, self.hooks = name, dict(hooks)
        quiet = lambda text: None  # noqa: E731
        self._error, self._warn, self._info = error or quiet, warn or quiet, info or quiet
        self.state = UNCONFIGURED
        self.error = ""  # why the last transition failed ('' after a success)
        self._lock = threading.RLock()

    def mute(self, sink: Callable[[str], None]) -> None:
        """Send every line to ``sink`` from now on (a node being destroyed: not through its rosout publisher)."""
        self._error = self._warn = self._info = sink

    def log(self, level: str, text: str) -> None:
        """``log(level, text)`` for the driver's own code: ``error``, ``warn`` or anything else (info)."""
        if level == "error":
            self._error(text)
        elif level == "warn":
            self._warn(text)
        else:
            self._info(text)

    @property
    def active(self) -> bool:
        return self.state == ACTIVE

    @property
    def configured(self) -> bool:
        return self.state in (INACTIVE, ACTIVE)

    def _call(self, transition: str) -> bool:
        hook = self.hooks.get(transition)
        try:
            if hook is not None:
                hook()
        except Exception as exc:  # noqa: BLE001 - any failure is a failed transition with one line, no traceback
            why = str(exc) if isinstance(exc, EXPECTED) else f"{type(exc).__name__}: {exc}"
            self.error = f"{transition} failed: {why}"
            self._error(f"{self.name}: {self.error}")
            return False
        return True

    def _run(self, transition: str) -> bool:
        with self._lock:
            sources, target = TRANSITIONS[transition]
            if self.state not in sources:
                self.error = f"{transition} refused: the driver is {self.state}"
                self._warn(f"{self.name}: {self.error}")
                return False
            if not self._call(transition):
                if transition == "configure":  # release what the failed configure had opened
                    error, _ = self.error, self._call("cleanup")
                    self.error = error
                return False
            self.state, self.error = target, ""
            return True

    def configure(self) -> bool:
        return self._run("configure")

    def activate(self) -> bool:
        return self._run("activate")

    def deactivate(self) -> bool:
        return self._run("deactivate")

    def cleanup(self) -> bool:
        return self._run("cleanup")

    def start(self) -> bool:
        """Configure and activate (the node's ``autostart``); False, with :attr:`error`, at the first failure."""
        return self.configure() and self.activate()

    def shutdown(self) -> bool:
        """From any state: deactivate when active, clean up when configured (each attempted even when the one
        before failed), then finalized; True when nothing failed. Again after that: nothing to do."""
        with self._lock:
            ok = True
            if self.state == ACTIVE:
                ok = self._call("deactivate")
            if self.state in (ACTIVE, INACTIVE):
                ok = self._call("cleanup") and ok
            self.state = FINALIZED
            return ok

    def diagnostics(self, report: tuple[str, str, dict] | None = None) -> tuple[str, str, dict]:
        """The driver's status: ``report`` (level, message, values; None when not configured) with the key
        ``lifecycle``. Active: as reported. Inactive: WARN (an ERROR stays) ``inactive: ...``. Unconfigured: WARN,
        ERROR after a failed configure (its reason in the message)."""
        level, message, values = report if report is not None else ("WARN", "", {})
        values = {**values, "lifecycle": self.state}
        if self.state == ACTIVE:
            return level, message, values
        if self.state == INACTIVE:
            return ("ERROR" if level == "ERROR" else "WARN"), "inactive: not armed (activate it)" + (
                f"; {message}" if message else ""), values
        if self.error:
            return "ERROR", f"{self.state}: {self.error}", values
        return "WARN", f"{self.state}: not configured (configure it)", values

    def refusal(self, what: str) -> str:
        """The reason ``what`` (e.g. a trajectory) is refused while not active."""
        return f"{what} refused: {self.name} is {self.state} (lifecycle): activate it first"
