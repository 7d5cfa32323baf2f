"""The lifecycle every acquisition backend shares (the DAQ's :class:`~hexapod_ros.hardware.daq.DaqBackend`, the
IMU's :class:`~hexapod_ros.hardware.imu.ImuBackend`): configure, then start, stop (a later start begins a new
stream), close (for good); and the node side of it, :class:`OwnsBackend`. No rclpy here."""
from __future__ import annotations

from typing import Callable

__all__ = ["Lifecycle", "OwnsBackend"]


class Lifecycle:
    """The configured / running / closed state and the checks of each step. Subclasses set ``error`` (the
    exception of a call out of order), ``what_closes`` and ``what_runs`` (the words of its messages), and implement
    ``_stop`` and, when there is something to release, ``_close``."""

    error: type[Exception] = RuntimeError
    what_closes = "backend"
    what_runs = "acquisition"

    def __init__(self, clock: Callable[[], int]):
        self.clock = clock
        self._configured = self._running = self._closed = False

    @property
    def configured(self) -> bool:
        return self._configured

    @property
    def running(self) -> bool:
        return self._running

    def _check_configure(self) -> None:
        if self._closed:
            raise self.error(f"configure: the {self.what_closes} is closed")
        if self._running:
            raise self.error(f"configure: stop the {self.what_runs} first")

    def _check_start(self) -> None:
        if not self._configured:
            raise self.error("start: configure() first")
        if self._running:
            raise self.error("start: already running")

    def stop(self) -> None:
        if self._running:
            try:
                self._stop()
            finally:
                self._running = False

    def close(self) -> None:
        if not self._closed:
            try:
                self.stop()
                self._close()
            finally:
                self._closed = True

    def _stop(self) -> None:  # pragma: no cover - optional hook
        pass

    def _close(self) -> None:  # pragma: no cover - optional hook
        pass


class OwnsBackend:
    """Mixin for a node whose ``backend`` attribute is a :class:`Lifecycle`: ``destroy_node`` closes it first (also
    when the node's construction failed before the backend existed). Put it before ``rclpy.node.Node``."""

    def destroy_node(self):
        backend = getattr(self, "backend", None)
        if backend is not None:
            backend.close()
        return super().destroy_node()
