"""A fake Galil DMC-4080 on 127.0.0.1: the ASCII command subset that :mod:`galil` uses, byte for byte, over TCP,
with a servo simulation of six actuators stepped at the controller's true servo period.

Time base (DMC-40x0 Command Reference, TM and TIME): ``TM n`` sets the sample period in us, "TM1000 actually
specifies a servo update rate of 976 us" and TIME ("the number of servo loop updates") "will be off by 2.4 % of the
actual time": the true period is n * 1000/1024 us (:func:`~.galil_timebase.servo_period_s`, 976.5625 us at the
default TM 1000). The TM entry gives the range: 187.5 us (normal firmware, 7-8 axes: the DMC-4080) to 20000 us,
resolution 31.25 us, allowed while moving; the fake refuses anything else with TC 6 (zero or negative, which turns
the servo loop off on the real controller, is not emulated and refused too). Servo sample n is at
``epoch + n * T_true`` on CLOCK_MONOTONIC, the fake rig's clock (:mod:`.fake_timeline`; a TM change re-bases the
epoch at the sample it executes); TIME is the sample count, and everything counted in samples (the heartbeat
check, DT segments, deceleration, the stop log) uses the true period.

Per axis: a PID on integer encoder counts (force command, clamped at the thrust limit) drives a mass (motor rotor
inertia reflected through the screw, plus a share of the platform) with viscous friction and a speed limit; the
encoder quantises the true length. The contour buffer (511 records) executes CD increments linearly over 2**DT
samples, counts underruns, and can be paused (DT -1). Limit switches sit in the stroke margins and stop the motion.

The simulation is locked to the fake rig's clock: every command first advances it to its arrival (the kernel's
receive time), and a thread keeps it advancing in between, never past a command already received, so command
effects land on the right servo sample. ``truth_log()`` gives the true lengths indexed by servo sample (and
``position_log()`` / ``true_length_log()`` by time) for other fakes (a DAQ fed by the twin); ``output_edges`` every
rising edge of an output (SB, OP) with the servo sample at which it took effect.

Also emulated as the DMC-40x0 documents it (User Manual ch. 5-7, Firmware Command Reference): the TC code table
(TC1 texts), variables (``name=expr``, ``MG name``; expr a number, ``TIME``, a variable or an operand), CW (with
``CW 1`` unsolicited messages go out with the high bit of every byte set, see :meth:`FakeGalil.unsolicited`), CN and
``_CN0`` (switches wired active-low or active-high, ``switch_polarity``, read through the configured CN), ER/OE/FL/BL/
DC, DL (program text up to ``\\``), XQ/HX and ``_XQn``, ``AB 1`` (motion only) and ``AB`` (motion and programs).
The downloaded protection program (label ``#HXPROT``, :mod:`.galil_protection`) is recognised by its label and its
semantics emulated exactly: heartbeat check every 2 ms while ``hxcm=1``, stop request, #POSERR, braking segments
after the queue. ST/AB in contour mode end the contour at once (no profile, the conservative reading of the
command reference); ST of an independent move (FE homing) decelerates at DC; a limit switch decelerates every moving
axis at SD (contour mode too: the reference names no exception), a software limit FL/BL at DC. ``stop_log`` records every stop with
its peak deceleration of the true motion (m/s^2, over 4 ms) and the travel after it.

Assumptions of the fake where the real controller's behaviour is not known here: a CD into a full buffer is
rejected with TC 32 (the real one may block) and a CD outside contour mode with TC 8; a limit switch in contour mode
decelerates all six axes at SD and ends contour mode; an empty buffer without the end record holds position (counted as an
underrun).

The concepts, each in its module: the command interpreter (:mod:`.fake_galil_commands`), the servo and contour
simulation (:mod:`.fake_galil_servo`), the protection program's emulation (:mod:`.fake_galil_program`), the TCP
server (:mod:`.fake_galil_server`) and the data record (:mod:`.fake_galil_record`); :class:`FakeGalil` holds the
controller's state, its life cycle, time base, fault injection and observation.
"""
from __future__ import annotations

import socket
import threading
import time
from collections import deque
from itertools import islice

import numpy as np

from hexapod_ros.core.geometry import Hexapod
from hexapod_ros.hardware.fake_galil_commands import (RECEIVED_MAX, TC_TEXT, TM_MAX_US, TM_MIN_US, TM_STEP_US,
                                                      CommandInterpreter, valid_tm)
from hexapod_ros.hardware.fake_galil_program import ProtectionProgram
from hexapod_ros.hardware.fake_galil_record import FakeDataRecord
from hexapod_ros.hardware.fake_galil_server import COALESCED_S, SO_TIMESTAMPNS, CommandServer
from hexapod_ros.hardware.fake_galil_servo import STUCK_S, AxisModel, ServoSimulation
from hexapod_ros.hardware.fake_timeline import now_ns
from hexapod_ros.hardware.galil_axes import AXES
from hexapod_ros.hardware.galil_client import CONTOUR_BUFFER
from hexapod_ros.hardware.galil_protection import LABEL, V_HOMED
from hexapod_ros.hardware.galil_scale import home_lengths
from hexapod_ros.hardware.galil_timebase import servo_period_s
from hexapod_ros.io.hexapod_file import load_hexapod

__all__ = ["FakeGalil", "AxisModel", "TC_TEXT", "RECEIVED_MAX", "COALESCED_S", "STUCK_S", "SO_TIMESTAMPNS",
           "TM_MIN_US", "TM_MAX_US", "TM_STEP_US"]


class FakeGalil(CommandInterpreter, ServoSimulation, ProtectionProgram, CommandServer):
    """Thread-based fake controller. ``start()`` (or the context manager) opens the server on ``.port``."""

    def __init__(self, hexapod: Hexapod | None = None, *, sample_time_us: int = 1000, motion_delay: float = 0.0,
                 initial_lengths=None, zero_lengths=None, model: AxisModel | None = None,
                 identity: str = "DMC4080 Rev 1.3h (fake)", serial: int = 40123, log_every: int = 1,
                 log_seconds: float = 120.0, homed: bool = False, cn: int = -1, switch_polarity: int = -1):
        self.hexapod = hexapod if hexapod is not None else load_hexapod()
        act = self.hexapod.actuator
        self.cpm = act.encoder_counts_per_rev / act.screw_lead
        if not valid_tm(sample_time_us):
            raise ValueError(f"sample_time_us {sample_time_us!r}: TM must be {TM_MIN_US:g} to {TM_MAX_US:g} us in "
                             f"steps of {TM_STEP_US:g}")
        self.sample_time_us = float(sample_time_us)  # TM as set (MG _TM)
        self.T = servo_period_s(self.sample_time_us)  # the true servo period, s
        self._tick = int(round(self.sample_time_us * 1_000_000))  # 1024 x the servo period in ns (an integer)
        self._epoch_n, self._epoch_ns, self._epoch_s = 0, 0, 0.0  # servo sample _epoch_n is at _epoch_ns
        self.model = model or AxisModel.of(self.hexapod, self.T)
        self.motion_delay = float(motion_delay)
        self.identity, self.serial = identity, serial
        zl = home_lengths(self.hexapod) if zero_lengths is None else np.broadcast_to(zero_lengths, (6,))
        il = zl if initial_lengths is None else np.broadcast_to(initial_lengths, (6,))
        self.home_switch = [float(v) for v in zl]  # home input edge at the home lengths
        self.rev_switch = act.min_length - act.stroke_margin / 2  # switches in the middle of the stroke margins
        self.fwd_switch = act.max_length + act.stroke_margin / 2
        self.log_every = max(1, int(log_every))
        self._lock = threading.RLock()
        self._tls = threading.local()  # per connection: the arrival time of the command being executed
        self._empty_at: dict = {}  # socket -> host time it was last seen with nothing unread
        self._inflight: dict = {}  # socket -> earliest arrival of the chunk its thread is executing
        # axis state
        self.L = [float(v) for v in il]  # true length, m
        self.v = [0.0] * 6
        # encoders read 0 at power-up wherever the actuators are; DP redefines them
        self._shift = [-int(np.floor((il[i] - zl[i]) * self.cpm + 0.5)) for i in range(6)]
        self.ref = [float(self._enc(i)) for i in range(6)]
        self.err_prev = [0] * 6
        self.integ = [0.0] * 6
        self.servo = [False] * 6
        self.speed = [25000.0] * 6  # SP, counts/s
        self.homing = [None] * 6  # None or +1/-1 direction while FE/HM runs
        self.home_state0 = [False] * 6
        self.forced_limit: dict = {}  # axis -> forward(bool)
        self.stop_code = [0] * 6
        # contour
        self.cm_axes = ""
        self.dt = 1
        self.paused = False
        self.buffer: list = []  # (increments list, n_exp) or "END"
        self.seg = None  # [increments, samples, done, start_refs]
        self.contour_run_at = None  # sim time from which segments may execute (after motion_delay)
        self.contour_started_at = None
        self.first_segment_time = None  # fake-clock time the first CD segment began executing
        self.first_segment_sample = None  # servo sample at which it began (its increment lands on the next)
        self.segment_end_sample = None  # servo sample at which the last segment completed
        self.segments_done = 0
        self.underruns = 0
        self._starved = False
        self.underrun_times: list = []
        # outputs
        self.outputs: dict = {}
        self.output_raised_at: dict = {}  # bit -> fake-clock time (s) of the servo sample of its last rising edge
        self.output_edges: list = []  # (bit, servo sample) of every rising edge of an output, in order
        self.stop_times: list = []  # host times of ST / AB
        self.stop_segments: list = []  # segments completed when each ST / AB arrived
        # I/O and faults
        self.received: list = []  # (time, command), the last RECEIVED_MAX at most
        self.tc_code = 0
        self._reject: list = []  # (prefix, code)
        self._frozen = threading.Event()
        self._clients: list = []
        # the true motion for other fakes: the last log_seconds of (time, counts), bounded
        self._log_t: deque = deque(maxlen=int(log_seconds / (self.T * self.log_every)))
        self._log_c: deque = deque(maxlen=int(log_seconds / (self.T * self.log_every)))
        self._log_L: deque = deque(maxlen=int(log_seconds / (self.T * self.log_every)))  # true lengths, m
        self._running = threading.Event()
        self._server = None
        self.port = None
        self._t0 = None
        self._steps = 0
        self._find: list = []
        self.drop_time = None
        self.drop_segments = None
        # controller memory: variables (a fresh controller is un-homed), configuration, program
        self.vars: dict = {V_HOMED: 1.0} if homed else {}
        self.cn = int(cn)  # CN first field as configured on the controller
        self.switch_polarity = int(switch_polarity)  # how the switches are wired: -1 active-low
        self.cw = 2
        self.er = [16384] * 6
        self.oe = [0] * 6
        self.fl = [2147483647] * 6
        self.bl = [-2147483648] * 6
        self.dc = [256000.0] * 6
        self.program_text = ""
        self.threads: dict = {}  # thread -> label
        self.sd = [256000.0] * 6  # SD: counts/s^2 at a limit switch
        self.decel_v = [None] * 6  # counts/s of a motion being stopped (at decel_a)
        self.decel_a = [0.0] * 6  # counts/s^2 of that stop: DC (ST, FL/BL) or SD (a limit switch)
        self._vref = [0.0] * 6  # the reference's velocity in the last servo sample, counts/sample
        self.stop_log: list = []  # one dict per stop: cause, t, peak_decel (m/s^2), travel_m, done
        self._open_stops: list = []
        self._vhist = deque(maxlen=5)
        self.ref_prev = list(self.ref)

    # life cycle
    def start(self, port: int = 0) -> "FakeGalil":
        """Listen on 127.0.0.1:``port`` (0: an ephemeral port, see :attr:`port`) and start the servo clock."""
        self._server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._server.bind(("127.0.0.1", int(port)))
        self._server.listen(8)
        self.port = self._server.getsockname()[1]
        self._epoch_n, self._epoch_ns = 0, now_ns()  # servo sample 0 (TIME 0) now
        self._epoch_s = self._t0 = self._epoch_ns * 1e-9
        self._running.set()
        for target in (self._accept_loop, self._sim_loop):
            threading.Thread(target=target, daemon=True, name=f"fake-galil-{target.__name__}").start()
        return self

    def close(self) -> None:
        self._running.clear()
        try:
            self._server.close()
        except OSError:
            pass
        self.drop_connection()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    def now(self) -> float:
        """The fake's clock: time.monotonic() seconds (same base as the client's timestamps)."""
        return time.monotonic()

    # the time base
    @property
    def servo_period_s(self) -> float:
        """The true servo period (s): TM * 1000/1024 us."""
        return self.T

    def servo_sample_time_ns(self, n: int) -> int:
        """CLOCK_MONOTONIC time (ns) of servo sample ``n`` (TIME = n): ``epoch + n * T_true``, exact in integers."""
        return self._epoch_ns + ((int(n) - self._epoch_n) * self._tick) // 1024

    def _time_of(self, n: int) -> float:
        """Fake-clock time (s) of servo sample ``n`` (float, for the simulation's own bookkeeping)."""
        return self._epoch_s + (n - self._epoch_n) * self.T

    @property
    def sample_count(self) -> int:
        """Servo samples simulated so far (the TIME operand), after advancing to now."""
        with self._lock:
            self._advance()
            return self._steps

    # fault injection
    def drop_connection(self) -> None:
        """Close every open client connection (the server keeps listening, as after a cable glitch)."""
        with self._lock:
            clients, self._clients = self._clients, []
            self._advance()
            self.drop_time = self.now()
            self.drop_segments = self.segments_done
        for s in clients:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            try:
                s.close()
            except OSError:
                pass

    def reject_next(self, command_prefix: str, code: int = 1) -> None:
        with self._lock:
            self._reject.append((command_prefix, int(code)))

    def trip_limit(self, axis, forward: bool = True) -> None:
        i = AXES.index(axis) if isinstance(axis, str) else int(axis)
        with self._lock:
            self._advance()
            self.forced_limit[i] = bool(forward)
            self._limit_hit(i, forward)

    def clear_limit(self, axis) -> None:
        i = AXES.index(axis) if isinstance(axis, str) else int(axis)
        with self._lock:
            self.forced_limit.pop(i, None)

    def freeze(self, on: bool = True) -> None:
        """Stop answering (commands are read and ignored); the servo loop keeps running."""
        (self._frozen.set if on else self._frozen.clear)()

    def unsolicited(self, text: str) -> None:
        """Send ``text`` unsolicited (as an ``MG`` from a program thread) to every connection: with CW 1 every
        byte has its high bit set; with CW 2 (the factory default) it is plain ASCII."""
        data = (text + "\r\n").encode("ascii")
        if self.cw == 1:
            data = bytes(b | 0x80 for b in data)
        with self._lock:
            clients = list(self._clients)
        for c in clients:
            try:
                c.sendall(data)
            except OSError:
                pass

    def program_running(self) -> bool:
        with self._lock:
            return LABEL in self.threads.values()

    # observation
    def counts(self) -> list:
        with self._lock:
            self._advance()
            return [self._enc(i) for i in range(6)]

    def lengths(self) -> np.ndarray:
        with self._lock:
            self._advance()
            return np.array(self.L)

    def _log_tail(self, since, strict: bool):
        """The log entries after ``since`` (or all), walking back from the newest: O(new samples) under the lock."""
        with self._lock:
            self._advance()
            n = len(self._log_t)
            if since is None:
                k = n
            else:
                k = 0
                for t in reversed(self._log_t):  # a deque iterates from the right end without copying
                    if (t <= since) if strict else (t < since):
                        break
                    k += 1
            if k == n:
                return list(self._log_t), list(self._log_c), list(self._log_L)
            tail = lambda d: list(islice(reversed(d), k))[::-1]  # noqa: E731
            return tail(self._log_t), tail(self._log_c), tail(self._log_L)

    def position_log(self, since: float | None = None):
        """(times (n,), counts (n, 6) int64) of the simulated encoders, every ``log_every`` servo samples; with
        ``since``, the samples at or after it (cost proportional to those, not to the log)."""
        t, c, _ = self._log_tail(since, strict=False)
        return np.array(t, dtype=float), np.array(c, dtype=np.int64).reshape(-1, 6)

    def true_length_log(self, since: float | None = None):
        """(times (n,), true actuator lengths (n, 6) in m, not quantised) after ``since``: the motion a load cell
        would feel (cost proportional to the samples returned)."""
        t, _, L = self._log_tail(since, strict=True)
        return np.array(t, dtype=float), np.array(L, dtype=float).reshape(-1, 6)

    def truth_log(self, since_sample: int | None = None):
        """(first servo sample, true lengths (n, 6) in m) of the logged samples after servo sample ``since_sample``
        (all with None), consecutive (``log_every`` apart), walking back from the newest: cost O(samples returned).
        When the log dropped samples after ``since_sample``, the first one returned is later than
        ``since_sample + log_every``: the jump shows the loss (never re-based)."""
        with self._lock:
            self._advance()
            n, e = len(self._log_L), self.log_every
            newest = (self._steps // e) * e  # the newest logged sample
            k = n if since_sample is None else max(0, min(n, (newest - int(since_sample)) // e))
            if k == 0:
                return (newest + e if since_sample is None else int(since_sample) + e), np.empty((0, 6))
            rows = list(islice(reversed(self._log_L), k))[::-1]
        return newest - (k - 1) * e, np.array(rows, dtype=float).reshape(-1, 6)

    def cd_received(self) -> int:
        with self._lock:
            return sum(1 for _, c in self.received if c.startswith("CD"))

    def contour_free(self) -> int:
        with self._lock:
            return CONTOUR_BUFFER - len(self.buffer)

    # --- data record (DR) ---
    _dr = None  # FakeDataRecord (hardware/fake_galil_record.py): built at the first servo step

    def _data_record(self) -> FakeDataRecord:
        self._dr = FakeDataRecord(self)
        return self._dr

    @property
    def data_record(self) -> FakeDataRecord:
        """The DR emulation: its UDP handle (``udp_port``), ``drop_records(k)``, ``log`` of the records built."""
        with self._lock:
            return self._dr or self._data_record()

    def _c_DR(self, arg):
        """DR n,h (Command Reference DR; see :mod:`.fake_galil_record`)."""
        code = (self._dr or self._data_record()).command(arg)
        return self._err(code) if code else None
    # --- end of data record (DR) ---
