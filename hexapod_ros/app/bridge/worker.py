"""The bridge's worker thread: takes checked-to-be trajectories off the queue and drives the contour streamer.

Per trajectory (each step first checks the latch of :class:`~hexapod_ros.app.bridge.state.BridgeState`): homed?, limit
switches clear?, the controller's time base (its TM: the true segment time, :meth:`ContourStreamer.timebase`), the
gate's whole check from the encoders' present position (resampled onto that segment grid), due time neither past nor
too far ahead, the streamer's own check of the segments, pre-load, release when sample 0 is due, stream. A refusal is a
``refused`` status; a stop is ``refused`` (nothing moved) or ``aborted`` (it had moved); any other exception stops the
axes and latches ERROR (``error`` status with the reason) -- the thread itself never dies of one.
"""
from __future__ import annotations

import threading
import time
import traceback

import numpy as np

from hexapod_ros.app.bridge.gate import Gate, Refused
from hexapod_ros.app.bridge.state import BridgeState, Latched
from hexapod_ros.hardware.galil import (ContourStreamer, GalilClient, GalilError, StreamAborted, TrajectoryRejected,
                                        axis_name)
from hexapod_ros.hardware.realtime import make_realtime

__all__ = ["Worker", "limit_text"]


def limit_text(forward, reverse) -> str:
    """'' when no switch is active, else e.g. 'forward limit switch active on actuator C (actuator 3)'."""
    return "; ".join(f"{'forward' if forward[i] else 'reverse'} limit switch active on actuator {axis_name(i)}"
                     for i in range(len(forward)) if forward[i] or reverse[i])


class Worker:
    """One thread (``start()``); the hooks are the owning bridge's: ``emit(tid, event, **extra)`` the status,
    ``clock_ns()`` the time stamps are in (ROS time), ``offset_ns`` that clock minus ``time.monotonic_ns()``,
    ``homed()``, ``fault(reason)`` (stop the axes and latch ERROR), ``settled()`` (lengths at rest or None)."""

    def __init__(self, state: BridgeState, gate: Gate, client: GalilClient, streamer: ContourStreamer,
                 client_lock: threading.Lock, *, emit, clock_ns, offset_ns: int, homed, fault, settled,
                 late_tolerance_s: float = 0.05, max_lead_s: float = 60.0, realtime_priority: int = 0):
        self.realtime_priority = int(realtime_priority)
        self.realtime_note = None  # why the thread could not be made real-time, if it could not
        self.state, self.gate, self.client, self.streamer = state, gate, client, streamer
        self.client_lock = client_lock
        self.emit, self.clock_ns, self.offset_ns = emit, clock_ns, offset_ns
        self.homed, self.fault, self.settled = homed, fault, settled
        self.late_tolerance_s, self.max_lead_s = float(late_tolerance_s), float(max_lead_s)
        self.thread: threading.Thread | None = None
        self._running = threading.Event()
        self.last_check_s = None  # seconds the last whole check took
        self.crashes = 0  # exceptions caught outside a trajectory (the loop itself)

    # ------------------------------------------------------------------------------------------------ thread
    def start(self) -> "Worker":
        self._running.set()
        self.thread = threading.Thread(target=self._loop, daemon=True, name="galil-bridge-worker")
        self.thread.start()
        return self

    def stop_thread(self, timeout: float = 2.0) -> None:
        self._running.clear()
        with self.state.cond:
            self.state.cond.notify_all()
        if self.thread is not None:
            self.thread.join(timeout)

    @property
    def alive(self) -> bool:
        return self.thread is not None and self.thread.is_alive()

    @property
    def age_s(self) -> float:
        """Seconds since the worker's loop (or the streaming loop it runs) last showed a sign of life."""
        return time.monotonic() - self.state.flag.last_poll

    def _loop(self) -> None:
        self.state.flag.worker_ident = threading.get_ident()
        if self.realtime_priority:
            self.realtime_note = make_realtime(self.realtime_priority)
        while self._running.is_set():
            self.state.flag.last_poll = time.monotonic()
            try:
                job = self.state.take(0.1)
                if job is not None:
                    self.run_one(*job)
            except Exception as exc:  # noqa: BLE001 - the worker must not die: stop, latch ERROR, go on
                self.crashes += 1
                try:
                    self.fault(f"bridge worker failed: {type(exc).__name__}: {exc}", traceback.format_exc())
                except Exception:  # noqa: BLE001 - even then: latch, the diagnostics say it
                    self.state.latch_now("error", f"bridge worker failed: {type(exc).__name__}: {exc}")
                finally:
                    self.state.leave()

    # ------------------------------------------------------------------------------------------- one trajectory
    def run_one(self, tid: str, req) -> None:
        """The whole pipeline for one trajectory (the state is in phase ``checking`` for ``tid``)."""
        st = self.state
        moved = False
        try:
            with self.client_lock:
                if not self.homed():
                    raise Refused("not homed: call ~/home", "homed")
                active = limit_text(*self.client.limit_switches())
                if active:
                    raise Refused(active, "limit_switch")
                cur = self.client.positions_counts()
                servo_s, _, seg_s = self.streamer.timebase()  # the controller's true time base, asked every time
                self.gate.segment_s = seg_s  # the gate resamples onto it
                checked = self.gate.check(req, self.client.scale.to_metres(cur))
                self.last_check_s = checked.check_s
                st.check()  # a stop during the check wins
                now = self.clock_ns()
                late = (now - checked.due_ns) * 1e-9
                if late > self.late_tolerance_s:
                    raise Refused(f"arrived and checked {late:.3f} s after its sample 0 was due (check "
                                  f"{checked.check_s:.3f} s)", "late")
                if -late > self.max_lead_s:
                    raise Refused(f"sample 0 is due in {-late:.1f} s, more than {self.max_lead_s:g} s ahead", "early")
                try:
                    self.streamer.plan(checked.segments, cur, seg_s)
                except TrajectoryRejected as exc:
                    raise Refused(str(exc), exc.kind) from None
                n_seg = len(checked.segments) - 1
                ready_ns = self.clock_ns()
                release_at = (checked.due_ns - self.offset_ns) * 1e-9
                st.enter("preloading", tid, lambda: f"release in {max(0.0, release_at - time.monotonic()):.3f} s")

                def released(t_mono):
                    nonlocal moved
                    moved = True
                    st.enter("streaming", tid, lambda: f"segment {min(n_seg, int((time.monotonic() - t_mono) / seg_s))}"
                                                       f" of {n_seg}")
                    arrived = req.arrived_ns
                    self.emit(tid, "triggered", stamp_ns=int(t_mono * 1e9) + self.offset_ns, due_ns=checked.due_ns,
                              arrived_before_due_s=None if arrived is None else (checked.due_ns - arrived) * 1e-9,
                              checked_before_due_s=(checked.due_ns - ready_ns) * 1e-9, check_s=checked.check_s,
                              servo_period_s=servo_s, segment_s=seg_s)

                rep = self.streamer.run(checked.segments, current_counts=cur, on_release=released,
                                        release_at=release_at)
            self.emit(tid, "done", segments=rep.segments, segment_s=rep.segment_s, min_queued=rep.min_queued,
                      underruns=rep.underruns,
                      max_poll_gap_s=round(rep.max_poll_gap_s, 6), polls=rep.polls)
        except Refused as exc:
            self.emit(tid, "refused", message=str(exc), kind=exc.kind)
        except (Latched, StreamAborted) as exc:
            self._ended(tid, exc, moved)
        except (GalilError, OSError) as exc:
            self._ended(tid, GalilError(f"controller: {exc}"), moved)
        finally:
            st.leave()

    def _ended(self, tid: str, exc: Exception, moved: bool) -> None:
        """A stop or a fault ended ``tid``: ``refused`` if nothing moved, else ``aborted`` with the lengths at rest.
        A fault that the operator did not ask for latches ERROR."""
        st = self.state
        if st.latch:  # a stop or a fault latched first: say why, and what the streamer did
            reason = f"{st.latch_reason} ({exc})"
        else:
            reason = str(exc)
            self.fault(f"{tid}: {exc}")
        if not moved:
            self.emit(tid, "refused", message=f"{reason}: nothing moved", kind=st.latch or "aborted")
            return
        extra = {}
        final = self.settled()
        if final is not None:
            extra["final_lengths"] = [float(v) for v in np.asarray(final)]
        rep = self.streamer.report
        self.emit(tid, "aborted", message=reason, max_poll_gap_s=round(rep.max_poll_gap_s, 6), polls=rep.polls,
                  **extra)
