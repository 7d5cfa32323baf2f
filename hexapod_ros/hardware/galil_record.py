"""The DMC-40x0 data record: its byte map (codec) and a client that receives it over a UDP handle.

Byte map (DMC-40x0 User Manual, ch. 4 "Data Record", the Data Record Map; Galil's gclib ``gclib_record.h``,
``GDataRecord4000``, gives the same offsets): little-endian ("the header information of the data records is formatted
in little endian", and so is every field).

- header, 4 bytes: byte 0 bit 7 always 1, bit 2 I block present, bit 1 T block, bit 0 S block; byte 1 bit k: axis
  block k (A = bit 0 ... H = bit 7) present; bytes 2-3 (UW) the record's size in bytes, header included.
- general (I) block, bytes 4-61: 04-05 UW sample number; 06-15 UB general inputs 1-80 (10 banks); 16-25 UB general
  outputs 1-80 (bank 0 bit 0 = output 1); 26-41 reserved; 42-49 UB Ethernet handle A-H status; 50 UB error code;
  51 UB thread status; 52-55 UL amplifier status; 56-59 UL contour segment count; 60-61 UW contour buffer space.
- S and T planes, 10 bytes each (62-71, 72-81): UW segment count, UW move status, SL distance, UW buffer space.
- per axis present, 36 bytes from 82: UW status, UB switches, UB stop code, SL reference position, SL motor position
  (TP), SL position error, SL auxiliary position, SL velocity (64 x TV), SL torque, UW analog input, UB hall
  inputs, UB reserved, SL user variable (ZA). A DMC-4080 record is 82 + 8 x 36 = 370 bytes (QZ: 8, 52, 26, 36).

DR (Command Reference DR): ``DR n,h`` sends the record every ``n`` servo samples to Ethernet handle ``h`` (0 = A ..
7 = H); ``DR 0`` stops it. Galil's gclib receives records over a UDP handle (gclib ``GRecordRate``/``GRecord`` with
``-s DR``); :class:`RecordStream` does the same: it opens a UDP socket to the controller, learns its handle with
``WH`` (answered ``IHx``), then asks for the records through the ordinary TCP client. Range of ``n``: 2 to 30000 at
TM 1000 (assumed here from the Command Reference's table, which asks for more samples at faster TM; see
:data:`DR_MIN`, :data:`DR_MAX`).

The 16-bit sample number is unwrapped into the controller's ``TIME`` (servo samples since reset, read once with
``MG TIME`` when the stream starts): the whole number of wraps between two records is resolved with the host's clock,
which never errs by anything near 2**16 samples (64 s), so a silence of any length unwraps correctly.
"""
from __future__ import annotations

import select
import socket
import struct
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from hexapod_ros.hardware.galil_timebase import servo_period_s

__all__ = ["AxisRecord", "Record", "RecordError", "RecordStream", "decode_record", "encode_record", "DR_MIN",
           "DR_MAX", "GENERAL_SIZE", "AXIS_SIZE", "record_size", "SampleUnwrapper", "UDP_PORT"]

UDP_PORT = 23  # the controller answers UDP on its command port as it does TCP (assumed, as gclib's UDP handle)
DR_MIN, DR_MAX = 2, 30000  # DR n: servo samples between records at TM 1000 (0 = off)
N_AXES_MAX = 8
GENERAL_SIZE = 82  # header + I block + S + T planes (4 + 52 + 26)
AXIS_SIZE = 36
WRAP = 1 << 16

_GENERAL = struct.Struct("<BBHH10s10s16x8sBBIIH" "HHiH" "HHiH")
_AXIS = struct.Struct("<HBBiiiiiiHBBi")
assert _GENERAL.size == GENERAL_SIZE and _AXIS.size == AXIS_SIZE


class RecordError(ValueError):
    """A datagram that is not a DMC-40x0 data record (the message says which byte or field)."""


@dataclass(frozen=True)
class AxisRecord:
    status: int = 0  # bit 0 motor off, bit 6 contour mode, bit 15 move in progress (User Manual, Axis Status)
    switches: int = 0  # bit 3 forward limit, bit 2 reverse limit, bit 1 home input (User Manual, Axis Switches)
    stop_code: int = 0  # as _SC (Command Reference SC)
    reference: int = 0  # counts
    motor: int = 0  # counts (TP)
    error: int = 0  # counts (TE)
    aux: int = 0
    velocity: int = 0  # 64 x TV
    torque: int = 0
    analog: int = 0
    halls: int = 0
    variable: int = 0  # ZA


@dataclass(frozen=True)
class Record:
    sample_number: int  # servo sample counter mod 2**16
    outputs: int = 0  # bit k = general output k + 1 (80 bits)
    inputs: int = 0  # bit k = general input k + 1
    error_code: int = 0
    thread_status: int = 0
    amplifier_status: int = 0
    segment_count: int = 0  # contour segments done (UL)
    buffer_space: int = 0  # contour buffer space left (_CM)
    handle_status: bytes = bytes(8)
    s_plane: tuple = (0, 0, 0, 0)
    t_plane: tuple = (0, 0, 0, 0)
    axes: tuple = field(default_factory=lambda: tuple(AxisRecord() for _ in range(N_AXES_MAX)))

    def output(self, n: int) -> bool:
        """General output ``n`` (1-based, as ``SB n``)."""
        return bool((self.outputs >> (int(n) - 1)) & 1)


def record_size(n_axes: int = N_AXES_MAX) -> int:
    return GENERAL_SIZE + AXIS_SIZE * int(n_axes)


def encode_record(rec: Record) -> bytes:
    """The bytes a DMC-40x0 sends for ``rec`` (every block present: I, S, T and ``len(rec.axes)`` axes A...)."""
    n = len(rec.axes)
    if not 0 <= n <= N_AXES_MAX:
        raise RecordError(f"data record: {n} axis blocks (at most {N_AXES_MAX})")
    head = _GENERAL.pack(0x87, (1 << n) - 1, record_size(n), rec.sample_number & 0xFFFF,
                         int(rec.inputs).to_bytes(10, "little"), int(rec.outputs).to_bytes(10, "little"),
                         bytes(rec.handle_status)[:8].ljust(8, b"\0"), rec.error_code & 0xFF, rec.thread_status & 0xFF,
                         rec.amplifier_status & 0xFFFFFFFF, rec.segment_count & 0xFFFFFFFF, rec.buffer_space & 0xFFFF,
                         *rec.s_plane, *rec.t_plane)
    return head + b"".join(_AXIS.pack(a.status & 0xFFFF, a.switches & 0xFF, a.stop_code & 0xFF, a.reference,
                                      a.motor, a.error, a.aux, a.velocity, a.torque, a.analog & 0xFFFF,
                                      a.halls & 0xFF, 0, a.variable) for a in rec.axes)


def decode_record(data: bytes) -> Record:
    """One data record (:class:`Record`), or :class:`RecordError` naming what is wrong."""
    b = bytes(data)
    if len(b) < GENERAL_SIZE:
        raise RecordError(f"data record: {len(b)} bytes, shorter than the {GENERAL_SIZE}-byte general block")
    (h0, h1, size, sn, inp, out, hs, ec, ts, amp, seg, buf, s0, s1, s2, s3, t0, t1, t2, t3) = _GENERAL.unpack_from(b)
    if not h0 & 0x80:
        raise RecordError(f"data record: header byte 0 is 0x{h0:02x}, bit 7 (always set) is clear")
    if h0 & 0x07 != 0x07:
        raise RecordError(f"data record: header byte 0 is 0x{h0:02x}: only records with the I, S and T blocks "
                          "(as DR sends them) are decoded")
    if size != len(b):
        raise RecordError(f"data record: header bytes 2-3 give {size} bytes, the datagram has {len(b)}")
    axes_present = [k for k in range(N_AXES_MAX) if h1 >> k & 1]
    if axes_present != list(range(len(axes_present))):
        raise RecordError(f"data record: header byte 1 is 0x{h1:02x}: axis blocks must be A, B, ... in order")
    if size != record_size(len(axes_present)):
        raise RecordError(f"data record: {size} bytes for {len(axes_present)} axis blocks, expected "
                          f"{record_size(len(axes_present))}")
    axes = tuple(AxisRecord(*(v for j, v in enumerate(_AXIS.unpack_from(b, GENERAL_SIZE + AXIS_SIZE * k)) if j != 11))
                 for k in axes_present)
    return Record(sample_number=sn, outputs=int.from_bytes(out, "little"), inputs=int.from_bytes(inp, "little"),
                  error_code=ec, thread_status=ts, amplifier_status=amp, segment_count=seg, buffer_space=buf,
                  handle_status=hs, s_plane=(s0, s1, s2, s3), t_plane=(t0, t1, t2, t3), axes=axes)


class SampleUnwrapper:
    """16-bit sample numbers -> the controller's servo-sample count (monotonic), with gap counting.

    ``anchor``: a full count read from the controller (``MG TIME``) shortly before the first record, or None (the
    first record's 16-bit number is then the count). ``period``: DR's n. A record whose number goes back (a UDP
    datagram reordered or repeated) is dropped (``dropped``); a step of more than ``period`` counts the records
    missing (``lost``); a step that is not a multiple of ``period`` counts as ``irregular`` (it should never happen).
    """

    def __init__(self, period: int, servo_period: float, anchor: int | None = None):
        self.period, self.T = int(period), float(servo_period)
        self.anchor = anchor
        self.last: int | None = None
        self._last_host = 0.0
        self.received = self.lost = self.dropped = self.irregular = 0
        self.first: int | None = None

    def add(self, sample_number: int, host_time: float) -> int | None:
        """The full servo-sample count of a record received at ``host_time`` (s, monotonic), or None if dropped."""
        sn = int(sample_number) & 0xFFFF
        if self.last is None:
            s = sn if self.anchor is None else int(self.anchor) + ((sn - int(self.anchor)) % WRAP)
            self.first = s
        else:
            d16 = (sn - self.last) % WRAP
            # the step nearest to the samples elapsed on the host's clock: d16 + k * 2**16, k >= -1 (k = -1: the
            # record is older than the last one, a reordered datagram)
            k = round(((host_time - self._last_host) / self.T - d16) / WRAP)
            d = d16 + max(-1, k) * WRAP
            if d <= 0:
                self.dropped += 1  # repeated or out of order
                return None
            if d % self.period:
                self.irregular += 1
            self.lost += max(0, d // self.period - 1)
            s = self.last + d
        self.last, self._last_host = s, host_time
        self.received += 1
        return s


class RecordStream:
    """The controller's data record over a UDP handle, received in a thread of its own.

    ``RecordStream(host, port, client, period_samples=2, on_records=cb).start()``: opens the UDP handle (``WH`` on
    it tells its letter), reads ``TIME`` and sends ``DR n,h`` through ``client`` (a :class:`~.galil.GalilClient`,
    thread-safe), then calls ``cb(servo_samples (k,) int64, motor_counts (k, 6) int64, outputs (k,) int64)`` with
    every batch of records (those received within ``batch_s`` of the first), axes A-F. ``stop()`` sends ``DR 0``.
    Counters: ``unwrap.received``, ``unwrap.lost`` (records missing in the sample numbers), ``bad`` (datagrams refused;
    ``last_error``). The callback runs in the receiving thread; an exception in it is kept in ``last_error``.
    """

    def __init__(self, host: str, port: int, client, period_samples: int = 2, on_records=None, *,
                 servo_period: float | None = None, timeout: float = 1.0, n_axes: int = 6, batch_s: float = 0.02):
        n = int(period_samples)
        if not DR_MIN <= n <= DR_MAX:
            raise ValueError(f"record period: {period_samples!r} servo samples, DR takes {DR_MIN} to {DR_MAX}")
        self.host, self.port, self.client, self.period = host, int(port), client, n
        self.on_records = on_records or (lambda s, c, o: None)
        self.T = float(servo_period) if servo_period is not None else servo_period_s(1000)
        self.timeout, self.n_axes, self.batch_s = float(timeout), int(n_axes), float(batch_s)
        self.sock: socket.socket | None = None
        self.handle = ""
        self.unwrap = SampleUnwrapper(n, self.T)
        self.bad = 0
        self.last_error = ""
        self._run = threading.Event()
        self._thread: threading.Thread | None = None

    # life cycle
    def start(self) -> "RecordStream":
        """Open the handle and start the records; raises :class:`OSError` / the client's GalilError on failure."""
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            s.connect((self.host, self.port))
            self.handle = self._ask_handle(s)
            try:
                anchor = int(float(self.client.command("MG TIME")))
            except (ValueError, TypeError):
                anchor = None
            self.unwrap = SampleUnwrapper(self.period, self.T, anchor)
            self.sock = s
            self._run.set()
            self._thread = threading.Thread(target=self._loop, daemon=True, name="galil-data-record")
            self._thread.start()
            self.client.command(f"DR {self.period},{'ABCDEFGH'.index(self.handle)}")
        except BaseException:
            self._run.clear()
            s.close()
            self.sock = None
            raise
        return self

    def _ask_handle(self, s: socket.socket) -> str:
        """``WH`` on the UDP handle: the controller answers ``IHx`` (x the handle's letter). Retried (UDP)."""
        deadline = time.monotonic() + self.timeout
        while time.monotonic() < deadline:
            s.send(b"WH\r")
            ready, _, _ = select.select([s], [], [], min(0.2, max(0.0, deadline - time.monotonic())))
            if not ready:
                continue
            try:
                reply = s.recv(2048).decode("ascii", "replace")
            except ConnectionRefusedError as exc:
                raise OSError(f"data record: UDP port {self.host}:{self.port} refused ({exc})") from exc
            text = reply.strip().lstrip(":").strip()
            if text.startswith("IH") and len(text) >= 3 and text[2] in "ABCDEFGH":
                return text[2]
        raise OSError(f"data record: no answer to WH on UDP {self.host}:{self.port} within {self.timeout:g} s")

    def stop(self) -> None:
        """``DR 0`` (best effort: the link may be gone), then end the thread and close the handle."""
        try:
            if self._run.is_set():
                self.client.command("DR 0")
        except Exception as exc:  # noqa: BLE001 - stopping on the way out: the controller may be unreachable
            self.last_error = f"DR 0: {exc}"
        self._run.clear()
        if self._thread is not None:
            self._thread.join(2.0)
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    @property
    def running(self) -> bool:
        return self._run.is_set()

    # receiving
    def _loop(self) -> None:
        s = self.sock
        while self._run.is_set():
            try:
                ready, _, _ = select.select([s], [], [], 0.1)
            except (OSError, ValueError):
                return
            if not ready:
                continue
            batch = []
            end = time.monotonic() + self.batch_s  # a batch spans batch_s: one callback per ~10 records, not per one
            while True:
                try:
                    data = s.recv(4096, socket.MSG_DONTWAIT)
                except (BlockingIOError, InterruptedError):
                    left = end - time.monotonic()
                    if left <= 0 or not self._run.is_set():
                        break
                    try:
                        select.select([s], [], [], left)
                    except (OSError, ValueError):
                        break
                    continue
                except OSError as exc:
                    self.last_error = f"data record socket: {exc}"
                    break
                now = time.monotonic()
                try:
                    rec = decode_record(data)
                except RecordError as exc:
                    self.bad += 1
                    self.last_error = str(exc)
                    continue
                if len(rec.axes) < self.n_axes:
                    self.bad += 1
                    self.last_error = f"data record: {len(rec.axes)} axis blocks, {self.n_axes} needed"
                    continue
                full = self.unwrap.add(rec.sample_number, now)
                if full is not None:
                    batch.append((full, [a.motor for a in rec.axes[:self.n_axes]], rec.outputs))
            if batch:
                samples = np.array([b[0] for b in batch], dtype=np.int64)
                counts = np.array([b[1] for b in batch], dtype=np.int64).reshape(-1, self.n_axes)
                outputs = np.array([b[2] & 0xFFFFFFFFFFFF for b in batch], dtype=np.int64)
                try:
                    self.on_records(samples, counts, outputs)
                except Exception as exc:  # noqa: BLE001 - a failing consumer must not end the reception
                    self.last_error = f"on_records: {type(exc).__name__}: {exc}"
