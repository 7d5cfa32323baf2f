"""The fake DMC-4080's servo simulation (a mixin of :class:`~.fake_galil.FakeGalil`, whose ``__init__`` holds the
state): six axes stepped at the controller's true servo period, TM x 1000/1024 us (DMC-40x0 Command Reference, TM
and TIME; :func:`~.galil_timebase.servo_period_s`).

Per axis (:class:`AxisModel`): a PID on integer encoder counts (force command, clamped at the thrust limit) drives a
mass (motor rotor inertia reflected through the screw, plus a share of the platform) with viscous friction and a
speed limit; the encoder quantises the true length. The contour buffer (511 records) executes CD increments linearly
over 2**DT samples, counts underruns, and can be paused (DT -1). Limit switches sit in the stroke margins and stop
the motion: a switch decelerates every moving axis at SD (Command Reference SD; contour mode too, the reference names
no exception), a software limit FL/BL at DC; ``stop_log`` records every stop with its peak deceleration of the true
motion (m/s^2, over 4 ms) and the travel after it. The simulation is locked to the fake rig's clock
(:mod:`.fake_timeline`): :meth:`ServoSimulation._sim_loop` keeps it advancing, never past a command already
received (:mod:`.fake_galil_server`).
"""
from __future__ import annotations

import math
import select
import threading
import time
from dataclasses import dataclass

import numpy as np

from hexapod_ros.core.geometry import Hexapod
from hexapod_ros.hardware.fake_timeline import now_ns
from hexapod_ros.hardware.galil_axes import N_AXES

__all__ = ["AxisModel", "ServoSimulation", "STUCK_S"]

STUCK_S = 2.0  # a connection with data waiting this long no longer holds the servo clock (its thread is stuck)


@dataclass
class AxisModel:
    mass: float  # kg, reflected rotor inertia + load share
    viscous: float  # N s/m
    max_force: float  # N
    max_speed: float  # m/s (motor speed limit)
    kp: float  # N per count
    kd: float  # N per (count / sample)
    ki: float  # N per (count * sample)

    @classmethod
    def of(cls, hexapod: Hexapod, sample_s: float, bandwidth_hz: float = 40.0, rotor_inertia: float = 1.8e-4):
        act = hexapod.actuator
        m = rotor_inertia * (2 * np.pi / act.screw_lead) ** 2 + hexapod.platform_mass / N_AXES
        w = 2 * np.pi * bandwidth_hz
        cpm = act.encoder_counts_per_rev / act.screw_lead
        return cls(mass=m, viscous=100.0, max_force=act.max_thrust, max_speed=act.max_motor_rpm / 60 * act.screw_lead,
                   kp=m * w * w / cpm, kd=2 * 0.8 * m * w / cpm / sample_s, ki=m * w ** 3 / 20 / cpm * sample_s)



class ServoSimulation:
    """The servo loop, the contour interpolation, the limit switches and the stop log of :class:`~.fake_galil.
    FakeGalil` (its state is set up there)."""

    _lock: threading.RLock

    def _enc(self, i: int) -> int:
        return math.floor((self.L[i] - self.home_switch[i]) * self.cpm + 0.5) + self._shift[i]

    def _sim_loop(self) -> None:
        """Keep the servo clock up with the wall clock. A real controller runs in real time; this process may not
        (a loaded host deschedules it): commands that arrived meanwhile wait in the sockets (or in a connection
        thread that has read them), so the loop never simulates past the time a connection was last seen with
        nothing unread (``_empty_at``) while it has data waiting, nor past a chunk being executed (``_inflight``):
        the connections execute them first, each at its arrival (:meth:`_serve`). Simulating past them ran the
        heartbeat check against heartbeats already received (a 50 ms deferral cap did, confirmed by
        test_heartbeats_received_while_the_fake_is_stalled_are_not_missed). A connection thread stuck that long
        (``STUCK_S``, e.g. blocked sending to a client that does not read) no longer holds the servo clock."""
        while self._running.is_set():
            with self._lock:
                clients = list(self._clients)
            t = time.monotonic()
            try:
                ready = set(select.select(clients, [], [], 0)[0]) if clients else set()
            except (OSError, ValueError):
                ready = set()
            bound = t
            for c in clients:
                if c in ready:
                    bound = min(bound, self._empty_at.get(c, t))
                elif c not in self._inflight:
                    self._empty_at[c] = t
            for a in list(self._inflight.values()):
                bound = min(bound, a)
            if bound < t - STUCK_S or self._frozen.is_set():
                bound = t
            with self._lock:
                self._advance(bound)
            time.sleep(0.002 if bound >= t else 0.0005)

    def _advance(self, until: float | None = None) -> None:
        """Step the servo simulation up to ``until`` (host monotonic time, s; default now): to the last servo sample
        at or before it."""
        t_ns = now_ns() if until is None else int(until * 1e9)
        target = self._epoch_n + ((t_ns - self._epoch_ns) * 1024) // self._tick
        while self._steps < target:
            self._step()

    def _limit_active(self, i: int):
        if i in self.forced_limit:
            return self.forced_limit[i]
        if self.L[i] >= self.fwd_switch:
            return True
        if self.L[i] <= self.rev_switch:
            return False
        return None

    def _limit_hit(self, i: int, forward: bool, switch: bool = True) -> None:
        """Stop like the real controller: the motion on the axis (in contour mode, on every axis) decelerates from
        the reference's speed at SD at a switch ("the linear deceleration rate of the motors when a limit switch has
        been reached", Command Reference SD), at DC at a software limit FL/BL; contour mode ends."""
        self._log_stop("limit" if switch else "soft_limit")
        self.stop_code[i] = 2 if forward else 3
        axes = range(6) if self.cm_axes else [i]
        for j in axes:
            if self.cm_axes:
                v = self._vref[j] / self.T
            elif self.homing[j] is not None:
                v = self.homing[j] * self.speed[j]
            else:
                v = self.decel_v[j] or 0.0
            self.decel_v[j] = v if v != 0.0 else None
            self.decel_a[j] = self.sd[j] if switch else self.dc[j]
        if self.cm_axes:
            self._end_contour()
        self.homing[i] = None

    def _log_stop(self, cause: str) -> None:
        """Open a stop_log entry: tracked until the axes are at rest (20 ms) or 3 s."""
        e = {"cause": cause, "t": self._time_of(self._steps), "peak_decel": 0.0, "travel_m": 0.0,
             "done": False, "_L0": list(self.L), "_rest": 0, "_n": 0}
        self.stop_log.append(e)
        self._open_stops.append(e)

    def _track_stops(self) -> None:
        self._vhist.append(list(self.v))
        if not self._open_stops or len(self._vhist) < 5:
            return
        a = max(abs(self._vhist[-1][i] - self._vhist[0][i]) / (4 * self.T) for i in range(6))
        still = max(abs(x) for x in self.v) < 1e-4
        for e in list(self._open_stops):
            e["_n"] += 1
            if e["_n"] > 4:  # the window lies after the event
                e["peak_decel"] = max(e["peak_decel"], a)
            e["travel_m"] = max(e["travel_m"], max(abs(self.L[i] - e["_L0"][i]) for i in range(6)))
            e["_rest"] = e["_rest"] + 1 if still else 0
            if e["_rest"] >= 20 or e["_n"] * self.T > 3.0:
                e["done"] = True
                self._open_stops.remove(e)

    def _end_contour(self) -> None:
        self.cm_axes = ""
        self.buffer.clear()
        self.seg = None
        self.contour_run_at = None
        self._starved = False

    def _step(self) -> None:
        self._steps += 1
        t = self._time_of(self._steps)
        m = self.model
        # contour interpolation
        if self.cm_axes and not self.paused and self.contour_run_at is not None and t >= self.contour_run_at:
            if self.seg is None:
                if self.buffer:
                    rec = self.buffer.pop(0)
                    if rec == "END":
                        self._end_contour()
                    else:
                        inc, n_exp = rec
                        if n_exp is None:
                            n_exp = self.dt
                        else:
                            self.dt = n_exp  # CD ...=n sets the interval from this record on
                        self.seg = [inc, 2 ** n_exp, 0, list(self.ref)]
                        if self.first_segment_time is None:
                            self.first_segment_time = t - self.T  # the segment begins at the previous sample
                            self.first_segment_sample = self._steps - 1
                        self._starved = False
                elif not self._starved:
                    self._starved = True
                    self.underruns += 1
                    self.underrun_times.append(t)
                    if max(abs(self.ref[i] - self.ref_prev[i]) for i in range(6)) > 0:
                        self._log_stop("underrun")
            if self.seg is not None:
                inc, n, done, start = self.seg
                done += 1
                for i in range(6):
                    self.ref[i] = start[i] + inc[i] * done / n
                self.seg[2] = done
                if done >= n:
                    self.seg = None
                    self.segments_done += 1
                    self.segment_end_sample = self._steps
        if self._steps % 2 == 0 and self.threads:
            self._run_program()
        vref = self._vref = [self.ref[i] - self.ref_prev[i] for i in range(6)]
        self.ref_prev = list(self.ref)
        for i in range(6):
            if self.decel_v[i] is not None:  # a motion stopping at DC or SD
                v = self.decel_v[i]
                dv = self.decel_a[i] * self.T
                v = 0.0 if abs(v) <= dv else v - math.copysign(dv, v)
                self.ref[i] += v * self.T
                self.decel_v[i] = None if v == 0.0 else v
            elif self.cm_axes and self.program_running() and abs(self.ref[i] - self._enc(i)) > self.er[i]:
                self._poserr()
            if self.cm_axes and (self.ref[i] > self.fl[i] or self.ref[i] < self.bl[i]) \
                    and self.stop_code[i] not in (2, 3):
                self._limit_hit(i, self.ref[i] > self.fl[i], switch=False)  # software limits: at DC
            lim = self._limit_active(i)
            if lim is not None and self.stop_code[i] not in (2, 3) and (self.cm_axes or self.homing[i]):
                self._limit_hit(i, lim)
            if self.homing[i] is not None:
                self.ref[i] += self.homing[i] * self.speed[i] * self.T
                if (self.L[i] > self.home_switch[i]) != self.home_state0[i]:
                    self.homing[i] = None
                    self.ref[i] = float(self._enc(i))
                    self.stop_code[i] = 9  # "Stopped after finding edge (FE)" (Command Reference, SC)
            enc = self._enc(i)
            if self.servo[i]:
                e = self.ref[i] - enc
                self.integ[i] += e
                f = m.kp * e + m.kd * (e - self.err_prev[i]) + m.ki * self.integ[i]
                self.err_prev[i] = e
                f = max(-m.max_force, min(m.max_force, f))
            else:
                f = 0.0
                self.ref[i] = float(enc)
                self.integ[i] = 0.0
                self.err_prev[i] = 0
            a = (f - m.viscous * self.v[i]) / m.mass
            v = self.v[i] + a * self.T
            v = max(-m.max_speed, min(m.max_speed, v))
            self.v[i] = v
            self.L[i] += v * self.T
            if self.L[i] > self.fwd_switch + 0.01:  # the hard stops behind the switches
                self.L[i], self.v[i] = self.fwd_switch + 0.01, 0.0
            elif self.L[i] < self.rev_switch - 0.01:
                self.L[i], self.v[i] = self.rev_switch - 0.01, 0.0
        self._track_stops()
        del vref
        if self._steps % self.log_every == 0:
            self._log_t.append(t)  # tuples of numbers: the collector untracks them (no GC pauses from the log)
            self._log_c.append(tuple([self._enc(i) for i in range(6)]))
            self._log_L.append(tuple(self.L))
        (self._dr or self._data_record()).step()  # --- data record (DR): records of this sample ---
