"""The DAQ's acquisition state for ``/diagnostics`` and the pairing of its trigger edges with the experiments.

ROS-free; not thread-safe (the caller holds its lock). ``mono`` times are ``time.monotonic()`` seconds, stamps ROS
clock nanoseconds.
"""
from __future__ import annotations

from hexapod_ros.contract import WRENCH_TOPIC
from hexapod_ros.core.sample_gaps import GapCounter
from hexapod_ros.hardware.trigger_edge import EdgeMatcher, Match

__all__ = ["DaqMonitor", "EDGE_WINDOW_S", "EDGE_GRACE_NS"]

#: an experiment's TRIGGER and its edge are paired when their stamps are this close
EDGE_WINDOW_S = 0.5
#: transport latency allowed beyond the matching window before an experiment is given up
EDGE_GRACE_NS = 2_000_000_000


class DaqMonitor:
    """State (``armed`` until the first block when a start trigger is set, ``running``, ``error``), the blocks'
    gaps (:class:`~hexapod_ros.core.sample_gaps.GapCounter`) and the trigger edges
    (:class:`~hexapod_ros.hardware.trigger_edge.EdgeMatcher` on the wrench stream, whose first_index is the DAQ's).

    :meth:`report` levels, first that applies: ERROR after an acquisition error, or when running and no block came
    for max(1 s, 3 blocks); WARN after a gap in the period, after an experiment was given up without an edge in the
    period, or while armed; else OK."""

    def __init__(self, backend: str, sample_rate: float, block_size: int, start_trigger: str | None):
        self.backend, self.sample_rate, self.block_size = backend, sample_rate, block_size
        self.start_trigger = start_trigger
        self.state = "armed" if start_trigger else "running"
        self.gaps = GapCounter()
        self.matcher = EdgeMatcher(WRENCH_TOPIC, window_s=EDGE_WINDOW_S)
        self.last_block_mono: float | None = None
        self.last_error = ""
        self._gap_in_period = self._edge_missing_in_period = False

    def block(self, first_index: int, n: int, mono_s: float) -> int:
        """A block of ``n`` samples at ``first_index``, published at ``mono_s``; returns the jump before it."""
        jump = self.gaps.push(first_index, n)
        if jump:
            self._gap_in_period = True
        self.last_block_mono = mono_s
        self.state = "running"
        return jump

    def error(self, text: str) -> None:
        self.last_error = text
        self.state = "error"

    def trigger(self, experiment_id: str, stamp_ns: int) -> list[Match]:
        """An experiment's TRIGGER event; the edges it pairs with."""
        return self.matcher.add_trigger(experiment_id, stamp_ns)

    def edge(self, sample_index: int, stamp_ns: int) -> list[Match]:
        """An edge the counter located at DAQ sample ``sample_index``; the experiments it pairs with."""
        return self.matcher.add_edge(stamp_ns, sample_index)

    def report(self, now_mono: float, now_ns: int) -> tuple[str, str, dict, list[str]]:
        """(level, message, diagnostics values, experiments given up now) of the period; starts the next one."""
        expired = self.matcher.expire(now_ns - EDGE_GRACE_NS)
        if expired:
            self._edge_missing_in_period = True
        mt = self.matcher
        stale = (self.state == "running" and self.last_block_mono is not None
                 and now_mono - self.last_block_mono > max(1.0, 3 * self.block_size / self.sample_rate))
        if self.state == "error":
            level, message = "ERROR", f"acquisition stopped: {self.last_error}"
        elif stale:
            level, message = "ERROR", f"no block for {now_mono - self.last_block_mono:.1f} s"
        elif self._gap_in_period:
            level, message = "WARN", f"lost samples: {self.gaps.lost} in {self.gaps.gaps} gap(s) so far"
        elif self._edge_missing_in_period:
            level, message = "WARN", f"{mt.experiments_without_edge} experiment(s) without a trigger edge"
        elif self.state == "armed":
            level, message = "WARN", f"armed, waiting for the start trigger on {self.start_trigger}"
        else:
            level, message = "OK", f"acquiring {self.sample_rate:g} S/s"
        g = self.gaps
        values = {"backend": self.backend, "state": self.state, "sample_rate": self.sample_rate,
                  "block_size": self.block_size, "blocks_published": g.blocks, "samples_published": g.samples,
                  "gaps": g.gaps, "lost_samples": g.lost, "last_first_index": -1 if g.last_first is None else
                  g.last_first, "start_trigger": self.start_trigger or "", "last_error": self.last_error,
                  "edges_located": mt.edges_located, "edges_unmatched": mt.edges_unmatched,
                  "experiments_without_edge": mt.experiments_without_edge,
                  "last_edge_index": -1 if mt.last_edge_index is None else mt.last_edge_index}
        self._gap_in_period = self._edge_missing_in_period = False
        return level, message, values, expired
