"""The fake DMC-4080's data record (DR): what the real controller sends, every n-th servo sample, to a UDP handle.

As the DMC-40x0 documents it (User Manual ch. 4 "Data Record"; Command Reference DR, WH; byte map in
:mod:`.galil_record`):

- The controller serves UDP on its command port; every UDP peer that talks to it gets an Ethernet handle, a
  letter A-H shared with the TCP connections (:meth:`FakeDataRecord.handle_of`). ``WH`` on a handle answers
  ``IHx``. Other commands over UDP are answered ``?`` here (the fake only needs WH there).
- ``DR n,h``: a record every ``n`` servo samples to handle ``h`` (0 = A .. 7 = H); ``DR 0`` stops. Refused (TC 6,
  "Number out of range") for ``n`` outside {0} and 2..30000, for ``h`` outside 0..7 or not an open UDP handle.
  Assumed where the reference is silent: ``DR n`` without ``h`` from a TCP handle is refused too (the real
  controller would send binary records on that TCP stream, which this project never asks for).
- The record of servo sample ``s`` (s counted from the DR command, every n-th) is built inside that servo step
  from the fake's state at that sample: sample number = ``TIME`` mod 2**16, motor positions = the encoder counts,
  reference positions, position errors, stop codes, switches (as ``_LF``/``_LR``/``_HM`` read them), general
  outputs, contour segment count and buffer space. It is then sent at once; under load the datagram may leave late
  (transport), but its content never depends on when a thread ran.

Fault injection: :meth:`FakeDataRecord.drop_records` (the next k datagrams are lost on the wire).
"""
from __future__ import annotations

import select
import socket
import threading

from hexapod_ros.hardware.galil_record import DR_MAX, DR_MIN, AxisRecord, Record, encode_record

__all__ = ["FakeDataRecord"]

HANDLES = "ABCDEFGH"


class FakeDataRecord:
    """DR for one :class:`~.fake_galil.FakeGalil` (``fake``); the UDP handle on ``udp_port`` (the TCP port's
    number when free). Built on first use by the fake; its thread ends with the fake (``fake._running``)."""

    def __init__(self, fake):
        self.fake = fake
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(("127.0.0.1", int(fake.port or 0)))
        except OSError:
            self.sock.bind(("127.0.0.1", 0))
        self.udp_port = self.sock.getsockname()[1]
        self.peers: dict = {}  # UDP peer address -> handle letter
        self.period = 0  # DR n (0: off)
        self.peer = None  # where records go
        self.start_step = 0  # servo sample of the DR command
        self.sent = 0
        self.dropped = 0
        self._drop = 0
        self.log: list = []  # (servo sample, trigger output bits) of every record built, the last 100000
        threading.Thread(target=self._serve, daemon=True, name="fake-galil-udp").start()

    # handles
    def handle_of(self, addr) -> str | None:
        """The handle of a UDP peer (a new one takes the next letter after the open TCP connections)."""
        if addr not in self.peers:
            used = len(self.fake._clients) + len(self.peers)
            if used >= len(HANDLES):
                return None
            self.peers[addr] = HANDLES[used]
        return self.peers[addr]

    def _serve(self) -> None:
        while self.fake._running.is_set():
            try:
                ready, _, _ = select.select([self.sock], [], [], 0.2)
                if not ready:
                    continue
                data, addr = self.sock.recvfrom(2048)
            except OSError:
                return
            out = []
            for line in data.decode("ascii", "replace").replace("\n", "").split("\r"):
                cmd = line.strip()
                if not cmd:
                    continue
                with self.fake._lock:
                    h = self.handle_of(addr)
                if h is None:
                    break  # no handle free: the controller does not answer
                out.append(f"IH{h}\r\n:" if cmd == "WH" else "?")
            if out:
                try:
                    self.sock.sendto("".join(out).encode("ascii"), addr)
                except OSError:
                    pass
        self.sock.close()

    # DR
    def command(self, arg: str) -> int:
        """``DR n[,h]`` from a TCP handle (under the fake's lock): 0, or the TC code of the refusal."""
        parts = [p.strip() for p in arg.split(",")]
        try:
            n = int(float(parts[0])) if parts[0] else 0
            h = int(float(parts[1])) if len(parts) > 1 and parts[1] else None
        except ValueError:
            return 6
        if n == 0:
            self.period, self.peer = 0, None
            return 0
        if not DR_MIN <= n <= DR_MAX or h is None or not 0 <= h < len(HANDLES):
            return 6
        peer = next((a for a, letter in self.peers.items() if letter == HANDLES[h]), None)
        if peer is None:
            return 6
        self.period, self.peer, self.start_step = n, peer, self.fake._steps
        return 0

    def drop_records(self, k: int) -> None:
        """Lose the next ``k`` datagrams on the wire (built, counted, never delivered)."""
        with self.fake._lock:
            self._drop += int(k)

    def step(self) -> None:
        """Called at the end of every servo step (under the fake's lock)."""
        if not self.period or (self.fake._steps - self.start_step) % self.period:
            return
        data = encode_record(self.record())
        s = self.fake._steps
        self.log.append((s, self.record_outputs()))
        if len(self.log) > 100_000:
            del self.log[:50_000]
        self.sent += 1
        if self._drop > 0:
            self._drop -= 1
            self.dropped += 1
            return
        try:
            self.sock.sendto(data, self.peer)
        except OSError:
            pass  # UDP: a full or closed peer loses the datagram

    def record_outputs(self) -> int:
        return sum(1 << (n - 1) for n, on in self.fake.outputs.items() if on and 1 <= n <= 80)

    def record(self) -> Record:
        """The record of the present servo sample, from the fake's state."""
        f = self.fake
        axes = []
        for i, ax in enumerate("ABCDEF"):
            ref, enc = int(round(f.ref[i])), f._enc(i)
            moving = f.homing[i] is not None or bool(f.cm_axes) or f.decel_v[i] is not None
            status = (0 if f.servo[i] else 1) | (0x40 if f.cm_axes else 0) | (0x8000 if moving else 0) \
                | (0x1000 if f.homing[i] is not None else 0)
            switches = (int(f._operand(f"_LF{ax}")) << 3) | (int(f._operand(f"_LR{ax}")) << 2) \
                | (int(f._operand(f"_HM{ax}")) << 1)
            vel = int(round(64 * f.v[i] * f.cpm))
            axes.append(AxisRecord(status=status, switches=switches, stop_code=int(f.stop_code[i]), reference=ref,
                                   motor=enc, error=ref - enc, velocity=vel))
        axes += [AxisRecord(status=1) for _ in range(2)]  # G, H: not wired, motor off
        threads = sum(1 << n for n in f.threads)
        return Record(sample_number=f._steps & 0xFFFF, outputs=self.record_outputs(), error_code=int(f.tc_code),
                      thread_status=threads, segment_count=int(f.segments_done),
                      buffer_space=511 - len(f.buffer), axes=tuple(axes))
