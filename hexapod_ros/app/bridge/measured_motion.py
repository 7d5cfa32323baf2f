"""The measured motion: the controller's data records turned into datum poses stamped in controller time.

Input: :class:`~hexapod_ros.hardware.galil_record.RecordStream` batches (servo samples, motor counts A-F, outputs).
Output, for ``/hexapod/measured_pose`` (channels and units as ``/hexapod/setpoint``, frame ``base``):

- :class:`PoseBlock`: the datum's pose relative to home by forward kinematics (eq. 6 of the paper, Newton,
  :func:`~hexapod_ros.core.kinematics.forward_kinematics`) of the lengths ``counts / counts_per_metre +
  zero_lengths`` (the client's :class:`~hexapod_ros.hardware.galil.CountScale`); ``first_index`` = records since the
  stream began, ``(s - s_first) / n`` for servo sample ``s`` (a jump = records lost, never re-based); ``sample_rate``
  = 1 / (n T), T the controller's true servo period (``GalilClient.servo_period_s``). One block per contiguous run of records.
- :class:`Edge`: the first record with the trigger output's bit set after one with it clear gives the edge in the
  controller's clock (its servo sample) and in the stream (its index: the first measured sample at or after the
  edge, fraction 0, the contract's meaning). An edge after lost records is flagged ``after_gap`` (it may lie in the
  gap).

Stamps (ROS clock, ns) follow the controller's sample count only: servo sample ``s`` is stamped ``anchor_ns + (s -
anchor_s) * T``. The anchor is the last edge, stamped at the due time of the release it belongs to (the bridge
releases when the trajectory's sample 0 is due: the contract's TRIGGER), so the measured motion is in the same time
as the setpoint. Before the first edge the anchor is the last record of a batch, stamped with the host's ROS time
when the batch arrived, the earliest such estimate kept (late by the UDP transport and the receiving thread's
latency, about a millisecond; nothing to align with then). The
release (``release(due_ns)``) and the edge's record come on two paths in either order: records after an edge wait
(at most ``hold_s``) for the release; a release more than ``match_s`` from where the old anchor puts the edge is not
this edge's.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from hexapod_ros.contract import MEASURED_POSE_TOPIC
from hexapod_ros.core.geometry import Hexapod
from hexapod_ros.core.kinematics import Datum, KinematicsError, forward_kinematics
from hexapod_ros.hardware.galil import CountScale, GalilError
from hexapod_ros.hardware.galil_record import RecordStream
from hexapod_ros.hardware.trigger_edge import EdgeMatcher

__all__ = ["PoseBlock", "Edge", "MeasuredMotion", "MeasuredMotionFeed"]


@dataclass(frozen=True)
class PoseBlock:
    first_index: int  # measured_pose sample index of the first row
    stamp_ns: int  # ROS time of the first row
    sample_rate: float  # Hz
    poses: np.ndarray  # (k, 6) datum pose relative to home: x y z m, roll pitch yaw rad
    servo_samples: np.ndarray  # (k,) controller servo sample of each row


@dataclass(frozen=True)
class Edge:
    servo_sample: int  # the first servo sample whose record shows the output high
    sample_index: int  # its measured_pose index
    stamp_ns: int  # ROS time (the release's due time when it was known)
    due_ns: int | None  # the release it was paired with, None if none
    after_gap: bool  # records were lost just before it: the edge may lie earlier, in the gap


class MeasuredMotion:
    """Records -> pose blocks and trigger edges (thread-safe; see the module docstring)."""

    def __init__(self, hexapod: Hexapod, datum_in_platform, scale: CountScale, period_samples: int,
                 servo_period: float, trigger_output: int | None = 1, clock_ns=time.time_ns,
                 hold_s: float = 0.5, match_s: float = 1.0):
        self.datum = Datum.of(hexapod, datum_in_platform)
        self.scale = scale
        self.n = int(period_samples)
        self.T = float(servo_period)
        self.sample_rate = 1.0 / (self.n * self.T)
        self.bit = 0 if not trigger_output else 1 << (int(trigger_output) - 1)
        self.clock_ns = clock_ns
        self.hold = max(1, int(round(hold_s * self.sample_rate)))
        self.match_ns = int(match_s * 1e9)
        self._lock = threading.Lock()
        self.first_sample: int | None = None
        self.anchor: tuple | None = None  # (servo sample, ROS ns)
        self._prev_sample: int | None = None
        self._prev_high: bool | None = None
        self._pose = np.zeros((1, 6))
        self._releases: list = []  # due_ns of releases not yet paired with an edge
        self._held: list = []  # (samples, poses) waiting for the release of a held edge
        self._held_edge: tuple | None = None  # (servo sample, after_gap)
        self.records = 0
        self.lost = 0
        self.fk_errors = 0
        self.last_error = ""
        self.edges: list = []

    def index_of(self, servo_sample: int) -> int:
        return (int(servo_sample) - self.first_sample) // self.n

    def stamp_of(self, servo_sample: int) -> int:
        s0, ns0 = self.anchor
        return ns0 + int(round((int(servo_sample) - s0) * self.T * 1e9))

    # inputs
    def release(self, due_ns: int) -> tuple[list, list]:
        """The bridge released a trajectory whose sample 0 was due at ``due_ns`` (ROS clock): the next edge is it.
        Returns (blocks, edges) a held edge lets go."""
        with self._lock:
            self._releases = self._releases[-9:] + [int(due_ns)]
            if self._held_edge is not None:
                return self._resolve()
            return [], []

    def add(self, servo_samples, counts, outputs) -> tuple[list, list]:
        """One batch of records: (pose blocks, edges) ready to publish."""
        s = np.asarray(servo_samples, dtype=np.int64)
        if s.size == 0:
            return [], []
        with self._lock:
            if self.first_sample is None:
                self.first_sample = int(s[0])
            if not self.edges:  # no edge yet: the batch's last record arrived just now (the least latency wins)
                now = int(self.clock_ns())
                if self.anchor is None or now - int(round((int(s[-1]) - self.anchor[0]) * self.T * 1e9)) \
                        < self.anchor[1]:
                    self.anchor = (int(s[-1]), now)
            poses, ok = self._poses(self.scale.to_metres(np.asarray(counts)))
            high = (np.asarray(outputs, dtype=np.int64) & self.bit) != 0 if self.bit else np.zeros(s.size, bool)
            blocks, edges = [], []
            start = 0
            for k in range(s.size):
                sk = int(s[k])
                gap = self._prev_sample is not None and sk - self._prev_sample > self.n
                if self._prev_sample is not None:
                    self.lost += max(0, (sk - self._prev_sample) // self.n - 1)
                rising = self._prev_high is False and bool(high[k])
                self._prev_sample, self._prev_high = sk, bool(high[k])
                self.records += 1
                if not rising:
                    continue
                b, e = self._emit(s[start:k], poses[start:k], ok[start:k])
                blocks += b
                edges += e
                if self._held_edge is not None:  # a second edge before the first one's release: let it go
                    b, e = self._resolve(wait=False)
                    blocks += b
                    edges += e
                start = k
                self._held_edge = (sk, gap)
                if self._releases:
                    b, e = self._resolve()
                    blocks += b
                    edges += e
            b, e = self._emit(s[start:], poses[start:], ok[start:])
            return blocks + b, edges + e

    # internals
    def _poses(self, lengths: np.ndarray):
        ok = np.ones(len(lengths), bool)
        try:
            x = forward_kinematics(self.datum, lengths, initial=self._pose)
        except KinematicsError as exc:
            x = np.full((len(lengths), 6), np.nan)
            for k in range(len(lengths)):  # the rows that converge, one by one
                try:
                    x[k] = forward_kinematics(self.datum, lengths[k:k + 1], initial=self._pose)[0]
                except KinematicsError:
                    ok[k] = False
            self.fk_errors += int((~ok).sum())
            self.last_error = f"forward kinematics: {exc}"
        if ok.any():
            self._pose = x[ok][-1:].copy()
        return x, ok

    def _emit(self, samples, poses, ok) -> tuple[list, list]:
        """Blocks of these rows (split at gaps and failed rows), or held while an edge waits for its release."""
        if len(samples) == 0:
            return [], []
        if self._held_edge is not None:
            self._held.append((samples, poses, ok))
            if sum(len(h[0]) for h in self._held) >= self.hold:  # no release came: stamp from the old anchor
                return self._resolve(wait=False)
            return [], []
        out = []
        idx = (samples - self.first_sample) // self.n
        cut = np.flatnonzero((np.diff(idx) != 1) | ~ok[1:] | ~ok[:-1]) + 1
        for a, b in zip(np.r_[0, cut], np.r_[cut, len(samples)]):
            if not ok[a]:
                continue
            out.append(PoseBlock(int(idx[a]), self.stamp_of(int(samples[a])), self.sample_rate, poses[a:b].copy(),
                                 samples[a:b].copy()))
        return out, []

    def _resolve(self, wait: bool = True):
        """The held edge gets its stamp: the due time of the pending release nearest to where the present anchor
        puts it, within ``match_s`` (that release and older ones are used up); else, unless ``wait``, the present
        anchor's. The anchor moves to the edge; the held rows go out."""
        s_edge, gap = self._held_edge
        predicted = self.stamp_of(s_edge)
        due_ns = None
        if self._releases:
            k = int(np.argmin([abs(d - predicted) for d in self._releases]))
            if abs(self._releases[k] - predicted) <= self.match_ns:
                due_ns = self._releases[k]
                del self._releases[:k + 1]
            else:
                self.last_error = (f"release due {self._releases[k]} ns is "
                                   f"{abs(self._releases[k] - predicted) * 1e-9:.3f} s from the edge at servo sample "
                                   f"{s_edge}: not paired")
        if due_ns is None and wait:
            return [], []
        stamp = predicted if due_ns is None else int(due_ns)
        self.anchor = (s_edge, stamp)
        edge = Edge(s_edge, self.index_of(s_edge), stamp, due_ns, gap)
        self.edges.append(edge)
        self._held_edge = None
        held, self._held = self._held, []
        blocks = []
        for samples, poses, ok in held:
            blocks += self._emit(samples, poses, ok)[0]
        return blocks, [edge]


class MeasuredMotionFeed:
    """The bridge's measured-motion chain, without ROS: :class:`RecordStream` -> :class:`MeasuredMotion` ->
    ``publish_block(PoseBlock)``; each edge, paired with the nearest TRIGGER within +-``window_s``
    (:class:`~hexapod_ros.hardware.trigger_edge.EdgeMatcher`, stream ``/hexapod/measured_pose``) ->
    ``publish_edge(Match)``. ``start()`` returns None, or why the data record cannot be used (the bridge then works
    without it). Callbacks run in the record thread (blocks, edges) or in the caller's (release, trigger)."""

    def __init__(self, client, host: str, port: int, datum_in_platform, period_samples: int,
                 trigger_output: int | None, clock_ns, publish_block, publish_edge, window_s: float = 0.5):
        self.client, self.host, self.port = client, host, int(port)
        self.datum_in_platform, self.n, self.trigger_output = datum_in_platform, int(period_samples), trigger_output
        self.clock_ns, self.publish_block, self.publish_edge = clock_ns, publish_block, publish_edge
        self.matcher = EdgeMatcher(MEASURED_POSE_TOPIC, window_s)
        self._lock = threading.Lock()
        self.motion: MeasuredMotion | None = None
        self.stream: RecordStream | None = None
        self.last_edge: Edge | None = None
        self.publish_error = ""

    def start(self) -> str | None:
        try:
            T = self.client.servo_period_s()
            self.motion = MeasuredMotion(self.client.hexapod, self.datum_in_platform, self.client.scale, self.n, T,
                                         self.trigger_output, self.clock_ns)
            self.stream = RecordStream(self.host, self.port, self.client, self.n, self._on_records,
                                       servo_period=T).start()
        except (GalilError, OSError, ValueError) as exc:
            self.stream = None
            return f"no data record from the controller ({exc})"
        return None

    def stop(self) -> None:
        if self.stream is not None:
            self.stream.stop()

    def _out(self, blocks, edges) -> None:
        try:
            for b in blocks:
                self.publish_block(b)
            for e in edges:
                self.last_edge = e
                with self._lock:
                    matches = self.matcher.add_edge(e.stamp_ns, e.sample_index)
                for m in matches:
                    self.publish_edge(m)
        except Exception as exc:  # noqa: BLE001 - publishing must not end the record thread
            self.publish_error = f"{type(exc).__name__}: {exc}"

    def _on_records(self, samples, counts, outputs) -> None:
        self._out(*self.motion.add(samples, counts, outputs))

    def release(self, due_ns: int) -> None:
        """The bridge released a trajectory whose sample 0 was due at ``due_ns`` (ROS ns)."""
        if self.motion is not None:
            self._out(*self.motion.release(due_ns))

    def trigger(self, experiment_id: str, stamp_ns: int) -> None:
        """A TRIGGER event of ``/hexapod/experiment``."""
        with self._lock:
            matches = self.matcher.add_trigger(experiment_id, stamp_ns)
        for m in matches:
            self.publish_edge(m)

    def expire(self, now_ns: int) -> list:
        with self._lock:
            return self.matcher.expire(now_ns)

    def diagnostics(self) -> dict:
        """The ``galil_bridge`` status values of the data record."""
        m, st, e = self.motion, self.stream, self.last_edge
        if st is None or m is None:
            return {"measured_records": 0, "lost_records": 0, "last_edge": ""}
        return {"measured_records": m.records, "lost_records": m.lost,
                "last_edge": "" if e is None else f"servo sample {e.servo_sample}, index {e.sample_index}"
                + (" (after lost records)" if e.after_gap else ""),
                "record_errors": st.bad + m.fk_errors,
                "record_error": st.last_error or m.last_error or self.publish_error}
