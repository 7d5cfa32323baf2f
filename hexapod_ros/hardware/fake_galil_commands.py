"""The fake DMC-4080's command interpreter (a mixin of :class:`~.fake_galil.FakeGalil`): the ASCII command subset
that :mod:`.galil_client` uses, byte for byte, as the DMC-40x0 documents it (User Manual ch. 5-7, Firmware Command
Reference).

The TC code table (TC1 texts), variables (``name=expr``, ``MG name``; expr a number, ``TIME``, a variable or an
operand), CW, CN and ``_CN0`` (switches wired active-low or active-high, read through the configured CN),
ER/OE/FL/BL/DC/SD, XQ/HX and ``_XQn``, ``AB 1`` (motion only) and ``AB`` (motion and programs), SB/CB/OP, SP, DP,
TM (187.5 us to 20000 us in steps of 31.25 us for a 7-8 axis DMC-4080, Command Reference TM; anything else TC 6),
CM/DT/CD, FE/HM/BG, TP/TE and MG of the operands. ST/AB in contour mode end the contour at once (no profile, the
conservative reading of the command reference); ST of an independent move (FE homing) decelerates at DC.
Assumptions where the real controller's behaviour is not known here: a CD into a full buffer is rejected with TC 32
(the real one may block) and a CD outside contour mode with TC 8.
"""
from __future__ import annotations

import math
import re
import threading

from hexapod_ros.hardware.galil_axes import AXES
from hexapod_ros.hardware.galil_client import CONTOUR_BUFFER
from hexapod_ros.hardware.galil_protection import LABEL, V_ARMED
from hexapod_ros.hardware.galil_timebase import servo_period_s

__all__ = ["TC_TEXT", "RECEIVED_MAX", "TM_MIN_US", "TM_MAX_US", "TM_STEP_US", "valid_tm", "CommandInterpreter"]

TC_TEXT = {  # DMC-40x0 Firmware Command Reference, TC (the codes the fake can raise, and their neighbours)
    1: "Unrecognized command", 2: "Command only valid from program", 3: "Command not valid in program",
    4: "Operand error", 5: "Input buffer full", 6: "Number out of range", 7: "Command not valid while running",
    8: "Command not valid when not running", 9: "Variable error", 10: "Empty program line or undefined label",
    11: "Invalid label or line number", 17: "ED, BN and DL not valid while program running",
    18: "Command not valid when contouring", 19: "Application strand already executing",
    20: "Begin not valid with motor off", 21: "Begin not valid while running",
    22: "Begin not possible due to Limit Switch", 32: "Segment buffer full", 41: "Contouring record range error",
    42: "Contour data being sent too slowly", 60: "Download error - line too long or too many lines",
    61: "Duplicate or bad label",
}

RECEIVED_MAX = 400_000  # commands kept in FakeGalil.received (the oldest half dropped beyond)
_CMD = re.compile(r"^([A-Z]{2})\s*(.*)$")
_ASSIGN = re.compile(r"^([a-z][a-z0-9]{0,7})\s*=\s*(.+)$")
_VAR = re.compile(r"^[a-z][a-z0-9]{0,7}$")
# TM (DMC-40x0 Command Reference): normal firmware, 7-8 axes (a DMC-4080): 187.5 us at least, 20000 at most,
# in steps of 31.25 us
TM_MIN_US, TM_MAX_US, TM_STEP_US = 187.5, 20000.0, 31.25


def valid_tm(x) -> bool:
    """A TM the DMC-4080 accepts (Command Reference TM; see TM_MIN_US)."""
    return (isinstance(x, (int, float)) and math.isfinite(x) and TM_MIN_US <= x <= TM_MAX_US
            and abs(x / TM_STEP_US - round(x / TM_STEP_US)) < 1e-9)


class CommandInterpreter:
    """Executes one command line (:meth:`_line`) on the state of :class:`~.fake_galil.FakeGalil`; a handler
    ``_c_XX`` per two-letter command."""

    _lock: threading.RLock

    def _line(self, line: str) -> str:
        out = []
        for cmd in line.split(";") if line else [""]:
            r = self._one(cmd.strip(" "))
            out.append(r)
            if r == "?":
                break
        return "".join(out)

    def _err(self, code: int) -> str:
        self.tc_code = code
        return "?"

    def _one(self, cmd: str) -> str:
        with self._lock:
            self._advance(getattr(self._tls, "arrival", None))  # the command acts at its arrival (see _sim_loop)
            self.received.append((self.now(), cmd))
            if len(self.received) > RECEIVED_MAX:  # bounded: a long campaign sends millions of commands
                del self.received[:RECEIVED_MAX // 2]
            for j, (prefix, code) in enumerate(self._reject):
                if cmd.startswith(prefix):
                    del self._reject[j]
                    return self._err(code)
            if cmd == "":
                return ":"
            if cmd == "\x12\x16":
                return self.identity + "\r\n:"
            ma = _ASSIGN.match(cmd)
            if ma:
                try:
                    self.vars[ma.group(1)] = self._expr(ma.group(2).strip())
                except (KeyError, ValueError):
                    return self._err(9)
                return ":"
            mt = _CMD.match(cmd)
            if not mt:
                return self._err(1)
            op, arg = mt.group(1), mt.group(2).strip()
            h = getattr(self, "_c_" + op, None)
            if h is None:
                return self._err(1)
            try:
                r = h(arg)
            except (ValueError, IndexError):
                return self._err(6)
            return r if r is not None else ":"

    # command handlers
    @staticmethod
    def _axes(arg: str) -> list:
        if not arg:
            return list(range(6))
        if any(ch not in AXES for ch in arg):
            raise ValueError(arg)
        return [AXES.index(ch) for ch in arg]

    @staticmethod
    def _ints(arg: str) -> list:
        return [int(float(v)) if v.strip() else None for v in arg.split(",")]

    def _c_TC(self, arg):
        if arg == "1":
            code = self.tc_code
            return f"{code} {TC_TEXT.get(code, 'Unknown error')}\r\n:" if code else "0\r\n:"
        return f"{self.tc_code}\r\n:"

    def _c_SH(self, arg):
        for i in self._axes(arg):
            if not self.servo[i]:
                self.ref[i] = float(self._enc(i))
                self.integ[i] = 0.0
            self.servo[i] = True

    def _c_MO(self, arg):
        if self.cm_axes:
            return self._err(7)
        for i in self._axes(arg):
            self.servo[i] = False

    def _c_ST(self, arg, log: bool = True):
        """Contour mode: the contour ends at the current interpolated point (no profile). Independent moves
        (FE homing) decelerate at DC."""
        self.stop_times.append(self.now())
        self.stop_segments.append(self.segments_done)
        if log:
            self._log_stop("ST")
        if self.cm_axes:
            self._end_contour()
        for i in self._axes(arg if arg != "S" else ""):
            if self.homing[i] is not None:
                self.decel_v[i] = self.homing[i] * self.speed[i]
                self.decel_a[i] = self.dc[i]
            self.homing[i] = None
            self.stop_code[i] = 4

    def _c_AB(self, arg):
        """AB: abort motion and programs; AB 1: motion only. Abrupt: the reference stops where the encoder is."""
        self.stop_times.append(self.now())
        self.stop_segments.append(self.segments_done)
        self._log_stop("AB")
        self._end_contour()
        if arg.strip() != "1":
            self.threads.clear()
        for i in range(6):
            self.homing[i] = None
            self.decel_v[i] = None
            self.ref[i] = float(self._enc(i))
            self.stop_code[i] = 7  # "Stopped by Abort command (AB)" (Command Reference, SC)

    def _six_set(self, arg, target: list, lo: float, hi: float, cast=int) -> None:
        for i, v in enumerate(arg.split(",")[:6]):
            if v.strip():
                x = float(v)
                if not lo <= x <= hi:
                    raise ValueError(v)
                target[i] = cast(x)

    def _c_ER(self, arg):
        self._six_set(arg, self.er, 1, 2147483647)

    def _c_OE(self, arg):
        self._six_set(arg, self.oe, 0, 3)

    def _c_FL(self, arg):
        self._six_set(arg, self.fl, -2147483648, 2147483647)

    def _c_BL(self, arg):
        self._six_set(arg, self.bl, -2147483648, 2147483647)

    def _c_DC(self, arg):
        self._six_set(arg, self.dc, 1024, 1073740800, float)

    def _c_SD(self, arg):
        self._six_set(arg, self.sd, 1024, 1073740800, float)

    def _c_CW(self, arg):
        n = int(arg.split(",")[0])
        if n not in (1, 2):
            raise ValueError(arg)
        self.cw = n

    def _c_CN(self, arg):
        n = int(arg.split(",")[0]) if arg.split(",")[0].strip() else self.cn
        if n not in (-1, 1):
            raise ValueError(arg)
        self.cn = n

    def _c_XQ(self, arg):
        lab, _, th = arg.partition(",")
        lab = lab.strip()
        if not lab.startswith("#") or lab not in self.program_text.split("\r"):
            return self._err(10)
        n = int(th) if th.strip() else 0
        if not 0 <= n <= 7:
            raise ValueError(th)
        if n in self.threads:
            return self._err(19)
        self.threads[n] = lab[1:]
        if lab[1:] == LABEL:
            self.vars[V_ARMED] = 1.0  # the program's first line

    def _c_HX(self, arg):
        if arg.strip():
            self.threads.pop(int(arg), None)
        else:
            self.threads.clear()

    def _set_output(self, n: int, on: bool) -> None:
        """A rising edge takes effect at the next servo update (sample ``_steps + 1``, the first one after the
        command): recorded with that sample in ``output_edges``."""
        if on and not self.outputs.get(n):
            k = self._steps + 1
            self.output_edges.append((n, k))
            self.output_raised_at[n] = self._time_of(k)
        self.outputs[n] = bool(on)

    def _c_SB(self, arg):
        n = int(arg)
        if not 1 <= n <= 16:
            raise ValueError(arg)
        self._set_output(n, True)

    def _c_CB(self, arg):
        n = int(arg)
        if not 1 <= n <= 16:
            raise ValueError(arg)
        self._set_output(n, False)

    def _c_OP(self, arg):
        """OP m: outputs 1-8 = the bits of m (Command Reference, OP; the other banks not emulated)."""
        m = int(float(arg.split(",")[0]))
        if not 0 <= m <= 255:
            raise ValueError(arg)
        for b in range(8):
            self._set_output(b + 1, bool(m >> b & 1))

    def _c_SP(self, arg):
        for i, v in enumerate(self._ints(arg)[:6]):
            if v is not None:
                if not 0 <= v <= 22_000_000:
                    raise ValueError(v)
                self.speed[i] = float(v)

    def _c_DP(self, arg):
        for i, v in enumerate(self._ints(arg)[:6]):
            if v is not None:
                self._shift[i] += int(v) - self._enc(i)
                self.ref[i] = float(v)
                self.err_prev[i] = 0
                self.integ[i] = 0.0

    def _c_TM(self, arg):
        """TM n (us): the servo period becomes n * 1000/1024 us from the next sample on (the epoch is re-based at
        the present sample, so sample times stay continuous); TM ? answers the value."""
        if arg.strip() == "?":
            return f"{self.sample_time_us:.4f}\r\n:"
        x = float(arg)
        if not valid_tm(x):
            raise ValueError(arg)
        self._epoch_ns, self._epoch_s = self.servo_sample_time_ns(self._steps), self._time_of(self._steps)
        self._epoch_n = self._steps
        self.sample_time_us, self.T = x, servo_period_s(x)
        self._tick = int(round(x * 1_000_000))

    def _c_CM(self, arg):
        if self.cm_axes:
            return self._err(7)
        axes = self._axes(arg)
        if len(axes) != 6:
            raise ValueError(arg)
        self.cm_axes = "".join(AXES[i] for i in axes)
        self.buffer.clear()
        self.seg = None
        self.paused = False
        self.contour_run_at = None
        self.contour_started_at = None
        self.first_segment_time = None
        self.first_segment_sample = None
        for i in range(6):
            self.stop_code[i] = 0

    def _c_DT(self, arg):
        n = int(arg)
        if n == -1:
            self.paused = True
            return None
        if not 0 <= n <= 8:
            raise ValueError(n)
        if n == 0:
            return None
        self.dt = n
        if self.cm_axes and (self.paused or self.contour_run_at is None):
            self.paused = False
            self.contour_run_at = self._time_of(self._steps + 2) + self.motion_delay
            self.contour_started_at = self.contour_run_at
        return None

    def _c_CD(self, arg):
        if not self.cm_axes:
            return self._err(8)
        if len(self.buffer) >= CONTOUR_BUFFER:
            return self._err(32)
        body, _, exp = arg.partition("=")
        vals = [v if v is not None else 0 for v in self._ints(body)]
        vals += [0] * (6 - len(vals))
        if len(vals) != 6:
            raise ValueError(arg)
        if exp.strip() == "0":
            self.buffer.append("END")
            return None
        n_exp = int(exp) if exp.strip() else None  # None: the DT in effect when the record executes
        if n_exp is not None and not 1 <= n_exp <= 8:
            raise ValueError(exp)
        self.buffer.append((vals, n_exp))
        if not self.paused and self.contour_run_at is None:
            self.contour_run_at = self._time_of(self._steps + 2) + self.motion_delay
            self.contour_started_at = self.contour_run_at
        return None

    def _c_FE(self, arg):
        self._find = self._axes(arg)

    _c_HM = _c_FE

    def _c_BG(self, arg):
        axes = self._axes(arg)
        for i in axes:
            if not self.servo[i]:
                return self._err(20)
            if self._limit_active(i) is not None:
                return self._err(22)
        for i in axes:
            if i in getattr(self, "_find", []):
                above = self.L[i] > self.home_switch[i]
                self.home_state0[i] = above
                self.homing[i] = -1.0 if above else 1.0
                self.stop_code[i] = 0
        self._find = []

    def _c_TP(self, arg):
        return ", ".join(f"{self._enc(i)}" for i in self._axes(arg)) + "\r\n:"

    def _c_TE(self, arg):
        return ", ".join(f"{int(round(self.ref[i])) - self._enc(i)}" for i in self._axes(arg)) + "\r\n:"

    def _expr(self, e: str) -> float:
        if e == "TIME":
            return float(self._steps)
        if _VAR.match(e):
            if e not in self.vars:
                raise KeyError(e)
            return self.vars[e]
        if e.startswith("_"):
            return self._operand(e)
        return float(e)

    def _operand(self, name: str) -> float:
        if _VAR.match(name):
            return self.vars[name]
        if name == "TIME":
            return float(self._steps)
        if name == "_CN0":
            return float(self.cn)
        mx = re.fullmatch(r"_XQ([0-7])", name)
        if mx:
            return 0.0 if int(mx.group(1)) in self.threads else -1.0
        if name == "_CM":
            return float(CONTOUR_BUFFER - len(self.buffer))
        if name == "_TM":
            return float(self.sample_time_us)
        if name == "_BN":
            return float(self.serial)
        if name == "_DT":
            return float(self.dt)
        m = re.fullmatch(r"_(LF|LR|BG|TP|TE|SC|HM)([A-H])", name)
        if not m or m.group(2) not in AXES:
            raise KeyError(name)
        i = AXES.index(m.group(2))
        k = m.group(1)
        if k in ("LF", "LR"):  # 0 when active, if CN matches how the switches are wired; inverted otherwise
            active = self._limit_active(i) is (k == "LF")
            return (0.0 if active else 1.0) if self.cn == self.switch_polarity else (1.0 if active else 0.0)
        if k == "BG":
            return 1.0 if (self.homing[i] is not None or self.cm_axes or self.decel_v[i] is not None) else 0.0
        if k == "TP":
            return float(self._enc(i))
        if k == "TE":
            return float(int(round(self.ref[i])) - self._enc(i))
        if k == "SC":
            return float(self.stop_code[i])
        return 1.0 if self.L[i] > self.home_switch[i] else 0.0  # _HM

    def _c_MG(self, arg):
        try:
            vals = [self._operand(p.strip()) for p in arg.split(",")]
        except KeyError:
            return self._err(9 if _VAR.match(arg.split(",")[0].strip()) else 1)
        return " ".join(f"{v:.4f}" for v in vals) + "\r\n:"
