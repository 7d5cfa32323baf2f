"""A contour-mode trajectory streamer for the Galil DMC-40x0 (:class:`ContourStreamer`) and its report.

Contour mode, not PVT: the planner already produces a dense joint-space trajectory, and contour mode executes exactly
those positions (``CD`` increments, linearly interpolated by the controller over ``2**DT`` servo samples) with no
profiler of its own in the way. Segments are integer encoder counts; the streamer rounds the *absolute* target of
every sample and sends differences of the rounded targets, so rounding never accumulates.

Segment rate: the default is the controller's default servo sample time (TM 1000) with ``DT 1``: 2 servo samples
per segment. The segment time can only be ``2**n`` samples (n = 1..8); 2 samples keep the tuned servo loop, are a
light load on the command interpreter and the TCP link, and let the 511-deep buffer hold about a second of motion
to ride over host jitter. ``dt_ms`` / ``segment_ms`` name the segment in TM's units (2**DT x TM us, "2 ms").

Time base (DMC-40x0 Command Reference, TM: "TM1000 actually specifies a servo update rate of 976 us"; TIME: "off by
2.4 % of the actual time"): the true servo period is TM x 1000/1024 us (:func:`~.galil_timebase.servo_period_s`),
so DT 1 at TM 1000 lasts 1.953125 ms, not 2. :meth:`GalilClient.servo_period_s` reads it from ``MG _TM``;
:meth:`ContourStreamer.timebase` derives the true segment time from it, the planned trajectory (e.g. 1 kHz) is
resampled onto that segment grid by linear interpolation of the checked lengths (:func:`resample`; the end padded
by holding the last sample, so the motion ends within one segment after plan), and everything that turns seconds
into samples or segments (queue-ahead, the drain deadline, the protection's heartbeat timeout and braking ramp)
uses the true period. Assuming 1 ms per sample would play every trajectory 2.4 % fast.

Start trigger: the buffer is pre-loaded while paused (``DT -1``); then ``SB <n>`` and ``DT <k>`` go out in one TCP
write, so the output rises when the controller is *told to begin the first segment* (within one command-interpreter
pass of the release of the buffer). Any delay between that and the actuators moving is the controller's/drives'
and is to be measured (the fake models it as ``motion_delay``).
"""
from __future__ import annotations

import math
import socket
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from hexapod_ros.hardware.galil_axes import ALL, N_AXES, axis_name
from hexapod_ros.hardware.galil_client import (CONTOUR_BUFFER, GalilClient, GalilConnectionError, GalilError,
                                               GalilLimitError, GalilPositionError)
from hexapod_ros.hardware.galil_protection import BRAKE_VARS, FAULT_TEXT, V_CONTOUR, V_FAULT, V_HEARTBEAT
from hexapod_ros.hardware.galil_segments import resample
from hexapod_ros.hardware.galil_timebase import dt_exponent
from hexapod_ros.hardware.galil_timebase import servo_period_s as tm_servo_period_s

__all__ = ["QUEUE_AHEAD_S", "QUEUE_AHEAD_M", "QUEUE_AHEAD_MAX_S", "StreamAborted", "TrajectoryRejected",
           "StreamReport", "ContourStreamer"]

QUEUE_AHEAD_S = 0.064  # least motion queued on the controller, s (the queue-low brake needs a margin above it)
QUEUE_AHEAD_M = 0.009  # most actuator travel queued: what a dead host leaves before the brake (plus braking)
QUEUE_AHEAD_MAX_S = 0.5  # most motion queued, s (at low speed the travel allows more)


class StreamAborted(GalilError):
    """The streamer stopped the motion on request (``stop()``) or because of an error (``__cause__``)."""


class TrajectoryRejected(ValueError):
    """A trajectory was refused before anything was sent: ``sample`` and ``axis`` (0-5) locate the first violation."""

    def __init__(self, message: str, sample: int, axis: int, kind: str):
        super().__init__(message)
        self.sample = sample
        self.axis = axis
        self.kind = kind


@dataclass
class StreamReport:
    segments: int = 0
    segment_s: float = 0.0  # the true segment time: 2**DT x servo_period_s
    servo_period_s: float = 0.0  # the controller's true servo period (TM x 1000/1024 us)
    dt: int = 0  # the DT exponent
    sent: int = 0
    min_free: int = CONTOUR_BUFFER  # smallest _CM seen (free slots: the margin to overflow)
    min_queued: int = CONTOUR_BUFFER  # smallest number of segments still queued while streaming (margin to starving)
    underruns: int = 0  # polls that found the buffer empty before the end record was sent
    polls: int = 0
    max_poll_gap_s: float = 0.0  # longest time between two polls (= between two heartbeats) while streaming
    trigger_time: float = math.nan  # host monotonic time of the SB + DT write
    end_time: float = math.nan
    final_counts: np.ndarray | None = None
    free_history: list = field(default_factory=list)  # (host time, _CM)


class ContourStreamer:
    """Streams a joint-space trajectory (N, 6) of actuator lengths through contour mode.

    ``run(lengths)``: checks every sample against the actuator stroke, speed and acceleration limits of the hexapod
    config (refusing the whole trajectory, before anything is sent, with the sample and actuator of the first
    violation), converts to integer count increments from the current encoder positions, pre-loads the buffer,
    raises the trigger output with the release of the first segment, keeps the buffer filled from its own ``_CM``
    replies, and stops (``client.stop()``) on any error (lost link, '?', limit switch, following error above
    ``max_position_error``, or :meth:`stop` from another thread) before raising.

    Segment k goes from sample k-1 to sample k; the first one begins at the time of sample 0, which is when the
    trigger output rises. The first segment also absorbs the (checked, at most ``start_tolerance_counts``) offset
    between the encoders and sample 0.

    ``dt_ms`` is the segment in TM's units (2**DT x TM us); its true length, ``segment_s`` = 2**DT x the controller's
    true servo period, is read from the controller by :meth:`timebase` (every :meth:`run` calls it): ``run(lengths,
    sample_rate=...)`` resamples a trajectory at its own rate onto that grid; without ``sample_rate`` the lengths
    must already be ``segment_s`` apart. ``queue_ahead_s`` and ``queue_ahead_max_s`` are converted to segments with
    the true segment time.
    """

    def __init__(self, client: GalilClient, *, dt_ms: float = 2.0, trigger_output: int | None = 1,
                 max_position_error: float = 0.005, queue_ahead_s: float = QUEUE_AHEAD_S, reserve_free: int = 8,
                 poll_s: float | None = None, start_tolerance_counts: int = 5, check_acceleration: bool = True,
                 emergency_timeout: float = 1.0, target_queued: int | None = None,
                 stop_event: threading.Event | None = None, queue_ahead_m: float | None = QUEUE_AHEAD_M,
                 queue_ahead_max_s: float = QUEUE_AHEAD_MAX_S):
        self.client = client
        self.hexapod = client.hexapod
        self.scale = client.scale
        self.dt_ms = float(dt_ms)
        self.trigger_output = trigger_output
        self.max_position_error = float(max_position_error)
        if target_queued is None and not (math.isfinite(queue_ahead_s) and queue_ahead_s > 0):
            raise ValueError(f"queue_ahead_s must be > 0, got {queue_ahead_s!r}")
        self._fixed_queue = None if target_queued is None else int(target_queued)  # a fixed queue, in segments
        self._queue_ahead_s, self._queue_ahead_max_s = float(queue_ahead_s), float(queue_ahead_max_s)
        # the queue is bounded by the travel it holds (queue_ahead_m), between target_queued and max_queued segments
        self.queue_ahead_m = None if queue_ahead_m is None or target_queued is not None else float(queue_ahead_m)
        self.reserve_free = int(reserve_free)
        # the time base: unknown until timebase() asks the controller
        self.servo_period_s: float | None = None
        self.dt: int | None = None
        self.segment_s: float | None = None
        self._size_queue(self.dt_ms / 1000.0)  # provisional (nominal) until timebase()
        self.poll_s = poll_s
        self.start_tolerance_counts = int(start_tolerance_counts)
        self.check_acceleration = check_acceleration
        self.emergency_timeout = emergency_timeout
        # stop_event: the owner's flag (e.g. the bridge's latch); run() never clears it, so a stop that came just
        # before a run() is not lost -- its owner clears it (a re-arm). Without it, a private flag cleared per run().
        self._own_stop = stop_event is None
        self._stop = threading.Event() if stop_event is None else stop_event
        self.report = StreamReport()

    @property
    def stop_event(self) -> threading.Event:
        return self._stop

    def _size_queue(self, segment_s: float) -> None:
        """The queue bounds in segments of ``segment_s`` (true) seconds."""
        if self._fixed_queue is not None:
            target = self._fixed_queue
        else:
            target = max(2, int(math.ceil(self._queue_ahead_s / segment_s - 1e-9)))
        self.target_queued = int(min(target, CONTOUR_BUFFER - self.reserve_free))
        self.queue_ahead_s = self.target_queued * segment_s
        self.max_queued = int(min(CONTOUR_BUFFER - self.reserve_free, max(self.target_queued, math.ceil(
            self._queue_ahead_max_s / segment_s - 1e-9)))) if self.queue_ahead_m is not None else self.target_queued

    def timebase(self) -> tuple[float, int, float]:
        """(true servo period s, DT exponent, true segment s) from the controller's TM (``MG _TM``); sizes the queue
        with them. :class:`GalilError` if ``dt_ms`` is not 2**n samples of that TM."""
        tm = self.client.sample_time_us()
        try:
            n = dt_exponent(self.dt_ms, tm)
        except ValueError as exc:
            raise GalilError(f"the controller's TM {tm:g}: {exc}", command="MG _TM") from None
        period = tm_servo_period_s(tm)
        self.servo_period_s, self.dt, self.segment_s = period, n, (2 ** n) * period
        self._size_queue(self.segment_s)
        return period, n, self.segment_s

    def stop(self) -> None:
        """Thread-safe: the streaming loop stops the motion at its next poll (within one poll period) and raises."""
        self._stop.set()

    # the independent check
    def plan(self, lengths, current_counts, segment_s: float | None = None) -> np.ndarray:
        """Check and convert lengths ``segment_s`` apart (default: the controller's true segment, asked once by
        :meth:`timebase`): (N-1, 6) int64 increments, or :class:`TrajectoryRejected`."""
        L = np.asarray(lengths, float)
        if L.ndim != 2 or L.shape[1] != N_AXES or L.shape[0] < 2:
            raise TrajectoryRejected(f"trajectory must be (N >= 2, 6) lengths, got {L.shape}", -1, -1, "shape")
        act = self.hexapod.actuator
        if segment_s is None:
            segment_s = self.segment_s if self.segment_s is not None else self.timebase()[2]
        T = float(segment_s)
        bad = ~np.isfinite(L)
        if bad.any():
            k, i = map(int, np.argwhere(bad)[0])
            raise TrajectoryRejected(f"sample {k}, actuator {axis_name(i)}: length is not finite", k, i, "finite")
        for kind, viol, lim in (("stroke (below minimum length)", L < act.min_length, act.min_length),
                                ("stroke (above maximum length)", L > act.max_length, act.max_length)):
            if viol.any():
                k, i = map(int, np.argwhere(viol)[0])
                raise TrajectoryRejected(
                    f"sample {k} (t = {k * T:.4f} s), actuator {axis_name(i)}: length {L[k, i]:.6f} m is outside "
                    f"the stroke: {kind} {lim:.6f} m", k, i, "stroke")
        cur = np.asarray(current_counts, dtype=np.int64)
        target = np.rint(self.scale.to_counts(L)).astype(np.int64)
        off = target[0] - cur
        if np.abs(off).max() > self.start_tolerance_counts:
            i = int(np.argmax(np.abs(off)))
            raise TrajectoryRejected(
                f"sample 0, actuator {axis_name(i)}: starts {off[i]} counts ({off[i] / self.scale.counts_per_metre:.6f}"
                f" m) from the actuator's position (tolerance {self.start_tolerance_counts} counts)", 0, i, "start")
        target[0] = cur
        inc = np.diff(target, axis=0)
        vmax_counts = act.max_speed * self.scale.counts_per_metre * T  # counts per segment
        over = np.abs(inc) > vmax_counts
        if over.any():
            k, i = map(int, np.argwhere(over)[0])
            raise TrajectoryRejected(
                f"sample {k + 1} (t = {(k + 1) * T:.4f} s), actuator {axis_name(i)}: speed "
                f"{abs(inc[k, i]) / self.scale.counts_per_metre / T:.4f} m/s above the limit {act.max_speed:g} m/s",
                k + 1, i, "speed")
        if self.check_acceleration:
            v = np.vstack([np.zeros((1, N_AXES), np.int64), inc, np.zeros((1, N_AXES), np.int64)])  # from, to rest
            dv = np.abs(np.diff(v, axis=0))
            amax = act.max_acceleration * self.scale.counts_per_metre * T * T + 2.0  # + quantisation of rounding
            over = dv > amax
            if over.any():
                k, i = map(int, np.argwhere(over)[0])
                a = dv[k, i] / self.scale.counts_per_metre / T / T
                raise TrajectoryRejected(
                    f"sample {k} (t = {k * T:.4f} s), actuator {axis_name(i)}: acceleration {a:.3f} m/s^2 above the "
                    f"limit {act.max_acceleration:g} m/s^2 (the trajectory must start and end at rest)", k, i,
                    "acceleration")
        return inc

    # streaming
    def run(self, lengths, current_counts=None, on_release=None, release_at: float | None = None,
            sample_rate: float | None = None) -> StreamReport:
        """Stream ``lengths`` (N, 6): at ``sample_rate`` Hz (resampled onto the true segment grid), or, without it,
        already ``segment_s`` apart; the buffer is pre-loaded, then released at the host monotonic time
        ``release_at`` (default: at once); ``on_release(host_monotonic_time)`` is called right after the release
        (the trigger output rises then)."""
        c = self.client
        rep = self.report = StreamReport()
        rep.servo_period_s, rep.dt, T = self.timebase()
        if self._own_stop:
            self._stop.clear()
        elif self._stop.is_set():
            raise StreamAborted("stop requested before the stream began: nothing sent")
        if c.protection is not None:
            fault = c.protection_fault()
            if fault is not None:
                raise GalilError(f"the controller protection latched '{fault}': nothing sent; re-arm it first "
                                 f"(rearm_protection) once the cause is cleared", command=f"MG {V_FAULT}")
        if current_counts is None:
            current_counts = c.positions_counts()
        if sample_rate is not None:
            lengths = resample(lengths, sample_rate, T)
        inc = self.plan(lengths, current_counts, T)  # raises before anything is sent
        n_seg = len(inc)
        rep.segments, rep.segment_s = n_seg, T
        poll = self.poll_s if self.poll_s is not None else min(max(T, 0.002), 0.01)
        max_err = self.max_position_error * self.scale.counts_per_metre
        cum = np.concatenate([[0.0], np.cumsum(np.abs(inc).max(axis=1))]) / self.scale.counts_per_metre  # m
        queries = ["MG _CM", f"TE {ALL}", *GalilClient.limit_queries()]
        guarded = c.protection is not None
        if guarded:
            queries += [f"{V_HEARTBEAT}=TIME", f"MG {V_FAULT}"]
        sent = 0
        try:
            n = c.contour_begin(self.dt_ms, paused=True)
            free = c.contour_free()
            k = self._room(cum, 0, 0, free, n_seg)
            if k:
                self._send(inc[:k], guarded)
            sent = k
            end_sent = False
            if sent == n_seg:
                self._end(guarded)
                end_sent = True
            elif guarded:  # only now, with the pre-load queued: the program watches the heartbeat and the queue
                c.commands([f"{V_HEARTBEAT}=TIME", f"{V_CONTOUR}=1"])
            if release_at is not None:  # the wait is part of the stream: this thread keeps the heartbeat up
                while not self._stop.is_set() and time.monotonic() < release_at:
                    if guarded:
                        c.heartbeat()
                    self._stop.wait(min(0.005, max(0.0, release_at - time.monotonic())))
                if self._stop.is_set():
                    raise StreamAborted("stop() requested before the release: nothing moved")
            rep.trigger_time = c.contour_release(n, self.trigger_output)
            if on_release is not None:
                on_release(rep.trigger_time)
            deadline = rep.trigger_time + n_seg * T + 5.0 + 10 * c.timeout  # the buffer must drain by then
            last_poll = rep.trigger_time
            while True:
                if self._stop.is_set():
                    raise StreamAborted("stop() requested: motion stopped (controlled stop)")
                replies = c.commands(queries)
                now = time.monotonic()
                rep.max_poll_gap_s = max(rep.max_poll_gap_s, now - last_poll)
                last_poll = now
                rep.polls += 1
                if guarded and int(float(replies[5])) not in (0,):
                    code = int(float(replies[5]))
                    raise GalilError(f"the controller protection stopped the motion: {FAULT_TEXT.get(code, code)}",
                                     command=f"MG {V_FAULT}")
                if now > deadline:
                    raise GalilError(f"the contour buffer did not drain by {deadline - rep.trigger_time:.1f} s "
                                     f"after the release")
                free = int(float(replies[0]))
                rep.free_history.append((now, free))
                rep.min_free = min(rep.min_free, free)
                if not end_sent:
                    queued = CONTOUR_BUFFER - free
                    rep.min_queued = min(rep.min_queued, queued)
                    if queued <= 0:
                        rep.underruns += 1
                self._check_status(replies[1], replies[2], replies[3], max_err)
                if end_sent:
                    if free >= CONTOUR_BUFFER:
                        break
                else:
                    k = self._room(cum, sent, CONTOUR_BUFFER - free, free, n_seg)
                    if k:
                        self._send(inc[sent:sent + k], guarded)
                        sent += k
                    if sent == n_seg:
                        self._end(guarded)
                        end_sent = True
                rep.sent = sent
                wake = time.monotonic() + poll
                while not self._stop.is_set() and time.monotonic() < wake:  # a lost link is seen at once
                    c.watch_link(min(0.001, max(0.0, wake - time.monotonic())))
            rep.sent = sent
            rep.end_time = time.monotonic()
            if self.trigger_output is not None:
                c.set_output(self.trigger_output, False)
            rep.final_counts = c.positions_counts()
            return rep
        except BaseException as exc:
            rep.sent = sent
            stopped = self._emergency_stop(released=not math.isnan(rep.trigger_time))
            if isinstance(exc, GalilError) and not isinstance(exc, (GalilLimitError, GalilConnectionError)):
                # a limit switch ends contour mode: the next CD is then rejected before a poll sees the switch
                try:
                    fwd, rev = c.limit_switches()
                    if fwd.any() or rev.any():
                        i = int(np.flatnonzero(fwd | rev)[0])
                        exc = GalilLimitError(f"{'forward' if fwd[i] else 'reverse'} limit switch active on actuator "
                                              f"{axis_name(i)}", i, bool(fwd[i]))
                except (GalilError, OSError):
                    pass
            note = "" if stopped else (" -- WARNING: the stop could not be delivered, the controller is NOT confirmed "
                                       "stopped")
            if isinstance(exc, StreamAborted):
                raise StreamAborted(str(exc) + note) from None
            if isinstance(exc, (GalilError, OSError)):
                raise StreamAborted(f"contour stream aborted after sending {sent} of {n_seg} segments: {exc}{note}",
                                    command=getattr(exc, "command", None), tc_text=getattr(exc, "tc_text", None),
                                    code=getattr(exc, "code", None)) from exc
            raise

    def _room(self, cum, sent: int, queued: int, free: int, n_seg: int) -> int:
        """How many segments to send now: the queue holds at most ``queue_ahead_m`` of the largest actuator travel
        (``cum``: its running sum, m) and between ``target_queued`` and ``max_queued`` segments."""
        k = self.target_queued - queued
        if self.queue_ahead_m is not None:
            done = max(0, sent - queued)  # segments already executed
            j = int(np.searchsorted(cum, cum[done] + self.queue_ahead_m, side="right")) - 1  # last one in budget
            k = max(k, min(j - sent, self.max_queued - queued))
        return max(0, min(k, free - self.reserve_free, n_seg - sent))

    def _send(self, rows, guarded: bool) -> None:
        """CD rows; with the protection, in the same write, the last row as the velocity the program brakes from."""
        if not guarded:
            self.client.contour_send(rows)
            return
        last = np.asarray(rows)[-1]
        self.client.commands([GalilClient.cd_line(r) for r in rows]
                             + [f"{v}={int(x)}" for v, x in zip(BRAKE_VARS, last)])

    def _end(self, guarded: bool) -> None:
        """The end record; the queue then ends at rest, so the program has nothing left to brake."""
        if guarded:
            self.client.commands(["CD " + ",".join(["0"] * N_AXES) + "=0", f"{V_CONTOUR}=0"])
        else:
            self.client.contour_end()

    def _check_status(self, te: str, lf: str, lr: str, max_err: float) -> None:
        fwd, rev = GalilClient.parse_limits(lf, lr)
        if fwd.any() or rev.any():
            i = int(np.flatnonzero(fwd | rev)[0])
            raise GalilLimitError(f"{'forward' if fwd[i] else 'reverse'} limit switch active on actuator "
                                  f"{axis_name(i)}", i, bool(fwd[i]))
        err = GalilClient.six_ints(te, "TE")
        if np.abs(err).max() > max_err:
            i = int(np.argmax(np.abs(err)))
            raise GalilPositionError(
                f"position error {err[i]} counts ({err[i] / self.scale.counts_per_metre * 1000:.3f} mm) on actuator "
                f"{axis_name(i)} above the threshold {self.max_position_error * 1000:g} mm", i, int(err[i]))

    def _emergency_stop(self, released: bool = True) -> bool:
        """client.stop() (the controlled stop): on the streaming link if it is up, else on a fresh connection.
        Before the release nothing moves: ST ends the paused contour. True if delivered."""
        c = self.client
        if c.connected:
            try:
                if not released:
                    c.command(f"ST {ALL}")
                    if c.protection is not None:
                        c.command(f"{V_CONTOUR}=0")
                    return True
                c.stop()
                return True
            except GalilError:
                pass
        try:
            e = GalilClient(c.host, c.port, timeout=self.emergency_timeout, hexapod=c.hexapod, scale=c.scale,
                            protection=c.protection)
            e._sock = socket.create_connection((c.host, c.port), timeout=self.emergency_timeout)
            e._sock.settimeout(self.emergency_timeout)
            try:
                e.stop()
            finally:
                e.close()
            return True
        except (GalilError, OSError):
            return False
