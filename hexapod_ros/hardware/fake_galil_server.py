"""The fake DMC-4080's TCP server (a mixin of :class:`~.fake_galil.FakeGalil`): the Ethernet ASCII protocol on
127.0.0.1, each command acting at its arrival.

Every command first advances the servo simulation to its arrival, the kernel's receive time of its chunk
(SO_TIMESTAMPNS, socket(7)), so command effects land on the right servo sample (:meth:`CommandServer._serve`); DL
takes everything up to the backslash as program text (DMC-40x0 Command Reference, DL).
"""
from __future__ import annotations

import socket
import struct
import threading
import time

__all__ = ["CommandServer", "SO_TIMESTAMPNS", "COALESCED_S"]

# Linux socket(7) SO_TIMESTAMPNS (= SCM_TIMESTAMPNS, asm-generic/socket.h); Python's socket module lacks the name
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
COALESCED_S = 0.005  # a chunk read this long after its socket was last seen empty waited: writes may have coalesced


class CommandServer:
    """Accepts connections and serves each in a thread of its own (:class:`~.fake_galil.FakeGalil` holds the
    state; :mod:`.fake_galil_commands` executes the lines)."""

    def _accept_loop(self) -> None:
        while self._running.is_set():
            try:
                s, _ = self._server.accept()
            except OSError:
                return
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            try:  # the kernel's arrival time of every chunk (SCM_TIMESTAMPNS, CLOCK_REALTIME)
                s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            except (OSError, AttributeError):
                pass
            with self._lock:
                self._clients.append(s)
            threading.Thread(target=self._serve, args=(s,), daemon=True, name="fake-galil-client").start()

    def _serve(self, s: socket.socket) -> None:
        """One connection: each command acts at its arrival, the kernel's receive time of its chunk
        (SO_TIMESTAMPNS). A chunk that waited (more than ``COALESCED_S`` after the socket was last seen empty: this
        thread was stalled) may hold several writes, stamped with the newest: its commands then act at times
        spread from that earliest possible arrival to the stamp, by their place in the chunk, so a heartbeat sent
        during the stall counts from about when it came, not from the end of the stall. An output change (SB, CB,
        OP) acts with the command after it, so that SB and DT in one write still execute on the same sample."""
        buf = b""
        dl = None
        try:
            while self._running.is_set():
                chunk, anc, _, _ = s.recvmsg(65536, 256)
                t_read = time.monotonic()
                if not chunk:
                    return
                stamp = self._arrival_time(anc)
                lower = min(stamp, self._empty_at.get(s, stamp))
                if stamp - lower <= COALESCED_S:
                    lower = stamp
                self._inflight[s] = lower
                if len(chunk) < 65536:  # all that had arrived was read
                    self._empty_at[s] = t_read
                base, size = -len(buf), len(chunk)
                buf += chunk

                def at(used: int) -> float:  # the arrival of the command ending ``used`` bytes into buf
                    return lower + (stamp - lower) * min(1.0, max(0.0, (base + used) / size))
                used = 0
                out = []
                while True:
                    if dl is not None:  # downloading: everything up to the backslash is program text
                        if b"\\" not in buf:
                            break
                        prog, buf = buf.split(b"\\", 1)
                        used += len(prog) + 1
                        self._tls.arrival = at(used)
                        out.append(self._download(dl + prog.decode("ascii", "replace")))
                        dl = None
                        continue
                    if b"\r" not in buf:
                        break
                    line, buf = buf.split(b"\r", 1)
                    used += len(line) + 1
                    # an output change acts with the command written after it (SB with the DT that releases the
                    # motion: one servo sample for both, even in a spread chunk)
                    with_next = line.lstrip().startswith((b"SB", b"CB", b"OP")) and b"\r" in buf
                    self._tls.arrival = at(used + (buf.index(b"\r") + 1 if with_next else 0))
                    text = line.replace(b"\n", b"").decode("ascii", "replace")
                    if self._frozen.is_set():
                        continue
                    if text.strip() == "DL":
                        with self._lock:
                            self.received.append((self.now(), "DL"))
                        out.append(":")
                        dl = ""
                        continue
                    out.append(self._line(text))
                self._inflight.pop(s, None)
                if out and not self._frozen.is_set():
                    s.sendall("".join(out).encode("ascii"))
        except OSError:
            return
        finally:
            self._inflight.pop(s, None)
            self._empty_at.pop(s, None)
            with self._lock:
                if s in self._clients:
                    self._clients.remove(s)
            try:
                s.close()
            except OSError:
                pass

    @staticmethod
    def _arrival_time(anc) -> float:
        """Host monotonic time at which the kernel received a chunk (its SCM_TIMESTAMPNS), else now."""
        now = time.monotonic()
        for level, kind, data in anc:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= 16:
                sec, nsec = struct.unpack("qq", data[:16])
                t = sec + nsec * 1e-9 - (time.time() - now)
                return min(now, t)
        return now
