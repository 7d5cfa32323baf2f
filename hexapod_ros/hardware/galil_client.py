"""The Galil DMC-40x0 motion controller over its Ethernet ASCII protocol: one TCP connection, its typed commands.

Protocol (the controller's own, no gclib): TCP port 23, each command ends with a carriage return; the controller
answers data (if any) followed by ``\\r\\n`` and then ``:`` (accepted) or just ``?`` (rejected); ``TC1`` then tells why
("1 Unrecognized command"). Axes A-F are the six actuators (1-6); a DMC-4080 has eight axes, so every axis-list
command names ``ABCDEF`` explicitly.

Hardening (DMC-40x0 User Manual, ch. 5 "Command Basics" and the Command Reference entries CW, TC, DL, XQ):
unsolicited messages (``MG`` from a program thread) are sent with the most significant bit of every byte set once
``CW 1`` is given, so the client sends ``CW 1`` at connect and strips every byte >= 0x80 from the reply stream (kept in
``unsolicited``), as Galil's own EPICS driver does. One lock per client covers every request/reply exchange, so
threads may share a client. Every wait has a timeout. Controller-side protection: :mod:`.galil_protection`.

Polling in one write (the bridge's feedback poll, the streamer's status poll): :meth:`GalilClient.commands` with
``TP ABCDEF`` and :meth:`GalilClient.limit_queries`, the replies read by :meth:`GalilClient.six_ints` and
:meth:`GalilClient.parse_limits`.
"""
from __future__ import annotations

import select
import socket
import threading
import time

import numpy as np

from hexapod_ros.core.geometry import Hexapod
from hexapod_ros.io.hexapod_file import load_hexapod
from hexapod_ros.hardware.galil_axes import ALL, AXES, N_AXES, axis_name
from hexapod_ros.hardware.galil_protection import (FAULT_TEXT, V_ARMED, V_CONTOUR, V_FAULT, V_HEARTBEAT, V_HOMED,
                                                   V_REQUEST, Protection)
from hexapod_ros.hardware.galil_scale import CountScale
from hexapod_ros.hardware.galil_timebase import dt_exponent
from hexapod_ros.hardware.galil_timebase import servo_period_s as tm_servo_period_s

__all__ = ["CONTOUR_BUFFER", "SC_FOUND_EDGE", "GalilError", "GalilConnectionError", "GalilLimitError",
           "GalilPositionError", "GalilClient"]

CONTOUR_BUFFER = 511  # _CM when the contour buffer is empty
SC_FOUND_EDGE = 9  # _SCx stop code: "Stopped after finding edge (FE)" (Command Reference, SC)


class GalilError(RuntimeError):
    """A controller error: ``command`` that failed and the controller's own ``TC1`` text (``tc_text``), if any."""

    def __init__(self, message: str, command: str | None = None, tc_text: str | None = None,
                 code: int | None = None):
        super().__init__(message)
        self.command = command
        self.tc_text = tc_text
        self.code = code


class GalilConnectionError(GalilError):
    """The TCP link failed: closed by the peer, refused, or no reply within the timeout."""


class GalilLimitError(GalilError):
    """A limit switch is active; ``axis`` (0-5) and ``forward`` say which."""

    def __init__(self, message: str, axis: int, forward: bool):
        super().__init__(message)
        self.axis = axis
        self.forward = forward


class GalilPositionError(GalilError):
    """An actuator's following error exceeded the threshold; ``axis`` (0-5)."""

    def __init__(self, message: str, axis: int, error_counts: int):
        super().__init__(message)
        self.axis = axis
        self.error_counts = error_counts


def _numbers(text: str) -> list:
    return [float(t) for t in text.replace(",", " ").split()]


class GalilClient:
    """One TCP connection to a Galil controller. Thread-safe: every request/reply exchange holds one lock."""

    def __init__(self, host: str, port: int = 23, timeout: float = 2.0, hexapod: Hexapod | None = None,
                 scale: CountScale | None = None, protection: Protection | None = None):
        self.host, self.port, self.timeout = host, int(port), float(timeout)
        self.hexapod = hexapod if hexapod is not None else load_hexapod()
        self.scale = scale if scale is not None else CountScale.of(self.hexapod)
        self._sock: socket.socket | None = None
        self._buf = b""
        self._lock = threading.RLock()
        self._uns = b""
        self.unsolicited: list = []  # unsolicited lines (high bit stripped), the last 100
        self.identity = ""  # firmware string from ^R^V
        self.serial_number = ""
        self.commands_sent = 0
        self.protection = protection  # set by install_protection(): the program runs on the controller

    # connection
    def connect(self) -> "GalilClient":
        with self._lock:
            try:
                self._sock = socket.create_connection((self.host, self.port), timeout=self.timeout)
            except OSError as exc:
                raise GalilConnectionError(f"cannot connect to Galil at {self.host}:{self.port}: {exc}") from exc
            self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._sock.settimeout(self.timeout)
            self._buf = b""
            self.identity = self.command("\x12\x16")  # ^R^V: model and firmware revision
            try:
                self.serial_number = self.command("MG _BN").strip()
            except GalilError:
                self.serial_number = ""
            try:
                self.command("CW 1")  # unsolicited messages with the high bit set, so that they can be told apart
            except GalilError:
                pass
            return self

    def reconnect(self) -> "GalilClient":
        """Close the link and open it again (an operator's request); the controller keeps its state and program."""
        with self._lock:
            self.close()
            return self.connect()

    def close(self) -> None:
        with self._lock:
            if self._sock is not None:
                try:
                    self._sock.close()
                finally:
                    self._sock = None

    @property
    def connected(self) -> bool:
        return self._sock is not None

    def __enter__(self) -> "GalilClient":
        if self._sock is None:
            self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # raw I/O
    def _send(self, data: bytes) -> None:
        if self._sock is None:
            raise GalilConnectionError("not connected")
        try:
            self._sock.sendall(data)
        except OSError as exc:
            self.close()
            raise GalilConnectionError(f"connection to Galil lost while sending: {exc}") from exc

    def _read_reply(self, cmd: str) -> tuple[bool, str]:
        """(accepted, data) of the next reply: data lines, then ':' or '?' at the start of a line; at most
        ``timeout`` s in all, however the bytes trickle in."""
        deadline = time.monotonic() + self.timeout
        while True:
            buf = self._buf
            for i, ch in enumerate(buf):
                if ch in (0x3A, 0x3F) and (i == 0 or buf[i - 1] == 0x0A):  # ':' or '?' opening a line
                    data = buf[:i].decode("ascii", "replace").strip()
                    self._buf = buf[i + 1:]
                    return ch == 0x3A, data
            if self._sock is None:
                raise GalilConnectionError(f"not connected (waiting for the reply to {cmd!r})", command=cmd)
            left = deadline - time.monotonic()
            if left <= 0:
                self.close()
                raise GalilConnectionError(f"no complete reply from Galil within {self.timeout:g} s to {cmd!r}",
                                           command=cmd)
            try:
                self._sock.settimeout(left)
                chunk = self._sock.recv(65536)
            except socket.timeout as exc:
                self.close()
                raise GalilConnectionError(f"no reply from Galil within {self.timeout:g} s to {cmd!r}",
                                           command=cmd) from exc
            except OSError as exc:
                self.close()
                raise GalilConnectionError(f"connection to Galil lost waiting for {cmd!r}: {exc}",
                                           command=cmd) from exc
            if not chunk:
                self.close()
                raise GalilConnectionError(f"Galil closed the connection (waiting for the reply to {cmd!r})",
                                           command=cmd)
            self._buf += self._solicited(chunk)

    def watch_link(self, timeout: float) -> None:
        """Wait up to ``timeout`` s for the controller to close the link, and raise :class:`GalilConnectionError`
        the moment it does (nothing is expected unasked on this handle; anything that comes is kept for the next
        reply). Used between polls so that a lost link is seen at once, not at the next poll."""
        with self._lock:
            self._watch_link(timeout)

    def _watch_link(self, timeout: float) -> None:
        if self._sock is None:
            raise GalilConnectionError("not connected")
        try:
            readable, _, _ = select.select([self._sock], [], [], max(0.0, timeout))
        except (OSError, ValueError) as exc:
            self.close()
            raise GalilConnectionError(f"connection to Galil lost: {exc}") from exc
        if not readable:
            return
        try:
            chunk = self._sock.recv(65536)
        except OSError as exc:
            self.close()
            raise GalilConnectionError(f"connection to Galil lost: {exc}") from exc
        if not chunk:
            self.close()
            raise GalilConnectionError("Galil closed the connection (between polls)")
        self._buf += self._solicited(chunk)

    def _solicited(self, chunk: bytes) -> bytes:
        """The bytes of ``chunk`` without the unsolicited ones (high bit set, CW 1), which go to ``unsolicited``."""
        if max(chunk) < 0x80:
            return chunk
        keep = bytes(b for b in chunk if b < 0x80)
        self._uns += bytes(b & 0x7F for b in chunk if b >= 0x80)
        while b"\n" in self._uns:
            line, self._uns = self._uns.split(b"\n", 1)
            self.unsolicited.append(line.decode("ascii", "replace").strip())
            del self.unsolicited[:-100]
        return keep

    def _tell_code(self, cmd: str) -> GalilError:
        try:
            ok, text = self._read_after_send("TC1")
        except GalilConnectionError:
            raise
        code = None
        if ok and text:
            head = text.split(None, 1)[0]
            code = int(float(head)) if head.replace(".", "", 1).isdigit() else None
        shown = cmd if cmd.isprintable() else repr(cmd)
        return GalilError(f"Galil rejected {shown!r}: {text or '(no TC1 text)'}", command=cmd,
                          tc_text=text, code=code)

    def _read_after_send(self, cmd: str) -> tuple[bool, str]:
        self._send(cmd.encode("ascii") + b"\r")
        return self._read_reply(cmd)

    def command(self, cmd: str) -> str:
        """Send one command; return its data ('' for none); on '?' ask TC1 and raise :class:`GalilError`."""
        with self._lock:
            ok, data = self._read_after_send(cmd)
            self.commands_sent += 1
            if not ok:
                raise self._tell_code(cmd)
            return data

    def commands(self, cmds) -> list:
        """Several commands in one TCP write (each on its own line, so each gets its own reply); their data.

        All replies are read before the first rejection (if any) is raised, so the link stays in step."""
        cmds = list(cmds)
        if not cmds:
            return []
        with self._lock:
            self._send(b"".join(c.encode("ascii") + b"\r" for c in cmds))
            out, bad = [], None
            for c in cmds:
                ok, data = self._read_reply(c)
                self.commands_sent += 1
                if not ok and bad is None:
                    bad = c
                out.append(data)
            if bad is not None:
                raise self._tell_code(bad)
            return out

    def download(self, program: str) -> None:
        """DL: the program text (lines of at most 80 characters) then the terminator ``\\``; the controller answers
        ':' to DL and ':' (or '?') at the end of the download (Command Reference, DL)."""
        lines = program.strip("\r\n").replace("\r\n", "\n").replace("\r", "\n").split("\n")
        for i, ln in enumerate(lines):
            if len(ln) > 80 or "\\" in ln:
                raise ValueError(f"program line {i + 1} is longer than 80 characters or holds a backslash: {ln!r}")
        with self._lock:
            self._send(b"DL\r" + "\r".join(lines).encode("ascii") + b"\\")
            bad = [not self._read_reply("DL")[0] for _ in range(2)]
            self.commands_sent += 1
            if any(bad):
                raise self._tell_code("DL")

    # typed helpers
    def servo_on(self) -> None:
        self.command(f"SH {ALL}")

    def motor_off(self) -> None:
        self.command(f"MO {ALL}")

    def stop(self, timeout: float = 2.0, take_timeout: float = 0.1) -> str:
        """Stop all six axes now, safely, and wait (up to ``timeout`` s) until they are at rest; returns how.

        With the protection program installed and armed: ``hxreq=1`` asks it for the controlled stop (contour
        mode: braking segments after the bounded queue, within the deceleration limit; otherwise ST, decelerating
        at DC), then the host waits (``take_timeout``) until the program has *taken* the request (it clears
        ``hxreq`` after latching fault 2), so the re-arm below never reads the fault before the program wrote it.
        A program that does not take it in time (disarmed, not running) gets ST. Without the program: ST. A
        contour-mode ST ends the contour without a profile (see :mod:`.galil_protection`), so it is the fallback
        only. ``AB 1`` (abort motion, keep programs) only if the axes are still moving at the timeout.

        Each exchange takes the client lock on its own (no lock across the waits), so a poller sharing this client
        keeps its replies paired and keeps polling while the axes brake."""
        how = "ST"
        try:
            if self.protection is not None:
                self.command(f"{V_REQUEST}=1")
                how = "protection"
                taken = time.monotonic() + take_timeout
                while self._var(V_REQUEST) != 0:
                    if time.monotonic() > taken:  # the program is not there to take it: stop it ourselves
                        self.commands([f"{V_REQUEST}=0", f"ST {ALL}"])
                        how = "ST"
                        break
                    time.sleep(0.002)
            else:
                self.command(f"ST {ALL}")
        except GalilConnectionError:
            raise
        except GalilError:
            self.command(f"ST {ALL}")
            how = "ST"
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if not self._in_motion():
                if how == "protection":
                    self._rearm_after_request()
                return how
            time.sleep(0.005)
        self.command(f"ST {ALL}")
        self.command("AB 1")
        return how + "+AB"

    def _in_motion(self) -> bool:
        moving = self.moving().any()
        if self.protection is not None:
            moving = moving or self._var(V_CONTOUR) != 0
        return bool(moving)

    def _rearm_after_request(self) -> None:
        """An operator stop is the host's own: re-arm the program unless a real fault (heartbeat, error) latched.
        Called only after the program took the request, so fault 2 is already written."""
        if self._var(V_FAULT) == 2:
            self.commands([f"{V_FAULT}=0", f"{V_ARMED}=1"])

    def _var(self, name: str) -> float:
        return float(self.command(f"MG {name}").strip())

    def positions_counts(self) -> np.ndarray:
        """TP: encoder positions (6,) int64."""
        return self.read_six_ints("TP")

    def position_errors(self) -> np.ndarray:
        """TE: following errors (6,) int64 (command minus actual, counts)."""
        return self.read_six_ints("TE")

    def positions_metres(self) -> np.ndarray:
        return self.scale.to_metres(self.positions_counts())

    def read_six_ints(self, cmd: str) -> np.ndarray:
        """``cmd ABCDEF`` (TP, TE, ...): its six values as (6,) int64 (:meth:`six_ints`)."""
        return self.six_ints(self.command(f"{cmd} {ALL}"), cmd)

    @staticmethod
    def six_ints(text: str, what: str) -> np.ndarray:
        """The six values (6,) int64 of a reply to ``what`` (e.g. a ``TP ABCDEF`` read in a batch of
        :meth:`commands`); :class:`GalilError` when it holds fewer."""
        v = _numbers(text)
        if len(v) < N_AXES:
            raise GalilError(f"{what} answered {text!r}: expected {N_AXES} values", command=what)
        return np.array([int(round(x)) for x in v[:N_AXES]], dtype=np.int64)

    @staticmethod
    def limit_query(kind: str) -> str:
        """The query of the six forward (``kind`` "F": ``MG _LFA,..``) or reverse ("R") limit switch inputs."""
        return "MG " + ",".join(f"_L{kind}{a}" for a in AXES)

    @staticmethod
    def limit_queries() -> list:
        """Both limit-switch queries (forward, reverse), for a batch of :meth:`commands`; :meth:`parse_limits`
        reads their replies."""
        return [GalilClient.limit_query("F"), GalilClient.limit_query("R")]

    def limit_switches(self) -> tuple[np.ndarray, np.ndarray]:
        """(forward_active (6,) bool, reverse_active (6,) bool). ``_LFx``/``_LRx`` read 0 when the switch is active
        (the default, active-low, CN -1 configuration)."""
        f, r = self.commands(self.limit_queries())
        return self.parse_limits(f, r)

    @staticmethod
    def parse_limits(f: str, r: str) -> tuple[np.ndarray, np.ndarray]:
        """(forward_active, reverse_active) (6,) bool from the replies to :meth:`limit_queries`."""
        fv, rv = _numbers(f), _numbers(r)
        if len(fv) < N_AXES or len(rv) < N_AXES:
            raise GalilError(f"limit switch query answered {f!r} / {r!r}")
        return np.array([x == 0 for x in fv[:N_AXES]]), np.array([x == 0 for x in rv[:N_AXES]])

    def set_output(self, n: int, on: bool) -> None:
        self.command(f"{'SB' if on else 'CB'} {int(n)}")

    def sample_time_us(self) -> float:
        """TM as set on the controller (``MG _TM``), us: the nominal sample time."""
        return float(self.command("MG _TM").strip())

    def servo_period_s(self) -> float:
        """The controller's true servo period, s: TM x 1000/1024 us (976.5625 us at TM 1000; module docstring)."""
        return tm_servo_period_s(self.sample_time_us())

    def moving(self) -> np.ndarray:
        return np.array([x != 0 for x in _numbers(self.command("MG " + ",".join(f"_BG{a}" for a in AXES)))])

    def home(self, speed: float | None = None, timeout: float = 120.0, poll: float = 0.02) -> None:
        """Homing on the hall-effect home switches: the homed flag cleared first (``hxhome=0``: a homing that does
        not finish leaves the controller un-homed), SP (speed), FE (find the switch edge), BG, wait until all six
        axes have stopped and settled (aborting on a limit switch or the timeout), check that every axis stopped
        *because it found its edge* (stop code ``_SCx`` = 9, "stopped after finding edge (FE)"; 4 = stopped by ST, 2/3
        = limit switch, 7 = AB, Command Reference SC), then DP 0 (define that position as zero) and ``hxhome=1``."""
        act = self.hexapod.actuator
        v = (0.02 if speed is None else float(speed))
        if not 0 < v <= act.max_speed:
            raise ValueError(f"homing speed {v} m/s outside (0, {act.max_speed}]")
        sp = int(round(self.scale.speed_to_counts(v)))
        self.command(f"{V_HOMED}=0")  # from here on the positions mean nothing until DP
        self.servo_on()
        self.command("SP " + ",".join([str(sp)] * N_AXES))
        self.command(f"FE {ALL}")
        self.command(f"BG {ALL}")
        deadline = time.monotonic() + timeout
        while True:
            if not self.moving().any():
                break
            fwd, rev = self.limit_switches()
            if fwd.any() or rev.any():
                i = int(np.flatnonzero(fwd | rev)[0])
                self.stop()
                raise GalilLimitError(f"homing: limit switch active on {axis_name(i)}", i, bool(fwd[i]))
            if time.monotonic() > deadline:
                self.stop()
                raise GalilError(f"homing did not finish within {timeout:g} s")
            time.sleep(poll)
        # the profiler is done at the switch edge, the actuators may still settle: wait until TP is still
        last = self.positions_counts()
        while True:
            time.sleep(max(poll, 0.05))
            now = self.positions_counts()
            if np.array_equal(now, last):
                break
            if time.monotonic() > deadline:
                self.stop()
                raise GalilError(f"homing: actuators did not settle within {timeout:g} s")
            last = now
        codes = [int(round(x)) for x in _numbers(self.command("MG " + ",".join(f"_SC{a}" for a in AXES)))]
        bad = [i for i, code in enumerate(codes[:N_AXES]) if code != SC_FOUND_EDGE]
        if len(codes) < N_AXES or bad:
            i = bad[0] if bad else 0
            why = {4: "stopped by ST", 2: "forward limit switch", 3: "reverse limit switch", 6: "aborted",
                   7: "aborted"}.get(codes[i] if i < len(codes) else -1, f"stop code {codes[i] if i < len(codes) else '?'}")
            raise GalilError(f"homing interrupted on {axis_name(i)} ({why}) before its home switch edge: not homed, "
                             f"positions not defined", command="MG _SC")
        self.command("DP " + ",".join(["0"] * N_AXES))
        self.command(f"{V_HOMED}=1")  # the controller keeps it across host reconnects (not across a reset)
        if self.protection is not None:  # the software limits mean something only now
            for c in [c for c in self.protection.setup_commands(self.scale, self.sample_time_us())
                      if c.startswith(("FL ", "BL "))]:
                self.command(c)

    def homed(self) -> bool:
        """True when the controller holds the homed flag that :meth:`home` sets after DP."""
        try:
            return self._var(V_HOMED) == 1
        except (GalilError, ValueError) as exc:
            if isinstance(exc, GalilConnectionError):
                raise
            return False

    def heartbeat(self) -> None:
        """Refresh the host heartbeat (``hxhb=TIME``, the controller's own clock) read by the protection program."""
        self.command(f"{V_HEARTBEAT}=TIME")

    def install_protection(self, protection: Protection) -> dict:
        """Check the limit-switch polarity (CN), set the error limit, software limits and deceleration, download
        and start the protection program; returns what was set. Raises :class:`GalilError` when unsafe."""
        with self._lock:
            cn = self._var("_CN0")
            if int(round(cn)) != protection.limit_polarity:
                raise GalilError(
                    f"limit switches configured CN {int(round(cn))} on the controller, but the switches are "
                    f"{'active-low' if protection.limit_polarity < 0 else 'active-high'} (CN "
                    f"{protection.limit_polarity}): refusing to drive; fix CN and restart", command="MG _CN0")
            ts = self.sample_time_us()
            setup = protection.setup_commands(self.scale, ts, homed=self.homed())  # in true servo periods
            for c in setup:
                self.command(c)
            self.download(protection.program())
            self.command(f"XQ #{protection.label},{protection.thread}")
            deadline = time.monotonic() + self.timeout
            while self._var(V_ARMED) != 1:
                if time.monotonic() > deadline:
                    raise GalilError(f"the protection program #{protection.label} did not start within "
                                     f"{self.timeout:g} s", command="XQ")
                time.sleep(0.005)
            self.protection = protection
            return {"commands": setup, "thread": protection.thread, "label": protection.label,
                    "sample_time_us": ts, "servo_period_s": tm_servo_period_s(ts),
                    "heartbeat_timeout_s": protection.heartbeat_timeout_s,
                    "decel_m_s2": protection.decel}

    def protection_fault(self) -> str | None:
        """The fault the controller program latched ('heartbeat lost', 'position error', ...) or None."""
        code = int(round(self._var(V_FAULT)))
        return None if code in (0, 2) else FAULT_TEXT.get(code, f"fault {code}")

    def rearm_protection(self) -> None:
        """Clear a latched controller fault and arm the program again (the axes must be at rest)."""
        if self.moving().any():
            raise GalilError("cannot re-arm the controller protection while the axes move")
        self.commands([f"{V_FAULT}=0", f"{V_REQUEST}=0", f"{V_CONTOUR}=0", f"{V_HEARTBEAT}=TIME", f"{V_ARMED}=1"])

    # contour mode
    def contour_begin(self, dt_ms: float, paused: bool = True) -> int:
        """CM ABCDEF and the segment time: returns the DT exponent n with 2**n samples == dt_ms. ``paused`` (DT -1)
        lets the buffer be pre-loaded; :meth:`contour_release` starts it."""
        n = dt_exponent(dt_ms, self.sample_time_us())
        self.command(f"CM {ALL}")
        self.command("DT -1" if paused else f"DT {n}")
        return n

    def contour_release(self, n: int, trigger_output: int | None = None) -> float:
        """Start the pre-loaded buffer; with ``trigger_output`` the ``SB`` goes out in the same write, just before
        the ``DT``. Returns the host time (monotonic) of the write."""
        cmds = ([f"SB {int(trigger_output)}"] if trigger_output is not None else []) + [f"DT {int(n)}"]
        t = time.monotonic()
        self.commands(cmds)
        return t

    def contour_free(self) -> int:
        """_CM: free slots in the contour buffer (511 = empty)."""
        return int(float(self.command("MG _CM").strip()))

    @staticmethod
    def cd_line(row) -> str:
        return "CD " + ",".join(str(int(v)) for v in row)

    def contour_send(self, increments_counts) -> None:
        """One CD per row of integer count increments (k, 6), in one write."""
        rows = np.asarray(increments_counts)
        if rows.ndim != 2 or rows.shape[1] != N_AXES:
            raise ValueError(f"increments must be (k, {N_AXES}), got {rows.shape}")
        self.commands([self.cd_line(r) for r in rows])

    def contour_end(self) -> None:
        """The end-of-contour record: the buffer runs out and contour mode ends (_CM returns to 511)."""
        self.command("CD " + ",".join(["0"] * N_AXES) + "=0")
