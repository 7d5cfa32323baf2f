"""The fake DMC-4080's emulation of the downloaded protection program (a mixin of :class:`~.fake_galil.FakeGalil`).

The program the host downloads (label ``#HXPROT``, :mod:`.galil_protection`) is recognised by its label and its
semantics emulated exactly, line for line: the heartbeat check every 2 ms while ``hxcm=1``, the queue-low check, the
stop request, #POSERR (OE 0), and the braking segments after the queue (#HXBRK); DL of the program text (DMC-40x0
Command Reference DL: lines of at most 80 characters, TC 60; duplicate labels, TC 61; not while a program runs,
TC 17).
"""
from __future__ import annotations

from hexapod_ros.hardware.galil_client import CONTOUR_BUFFER
from hexapod_ros.hardware.galil_protection import (BRAKE_VARS, LABEL, V_ARMED, V_CONTOUR, V_DV, V_FAULT, V_HEARTBEAT,
                                                   V_LOW, V_REQUEST, V_TIMEOUT, braking_increments)

__all__ = ["ProtectionProgram"]


class ProtectionProgram:
    """#HXLOOP, #POSERR, #HXBRK and DL of :class:`~.fake_galil.FakeGalil` (its state is set up there)."""

    def _var(self, name: str, default: float = 0.0) -> float:
        return float(self.vars.get(name, default))

    def _run_program(self) -> None:
        """#HXLOOP: every 2 ms (WT 2)."""
        if LABEL not in self.threads.values() or self._var(V_ARMED) != 1:
            return
        if self._var(V_CONTOUR) == 1 and (self._steps - self._var(V_HEARTBEAT)) > self._var(V_TIMEOUT):
            self.vars[V_FAULT] = 1.0
            self._brake("heartbeat")
        elif self._var(V_CONTOUR) == 1 and CONTOUR_BUFFER - len(self.buffer) > self._var(V_LOW, CONTOUR_BUFFER):
            self.vars[V_FAULT] = 4.0
            self._brake("queue_low")
        elif self._var(V_REQUEST) == 1:
            self.vars[V_FAULT] = 2.0
            self._brake("request")

    def _poserr(self) -> None:
        """#POSERR (OE 0): brake, fault 3."""
        if "#POSERR" in self.program_text and self._var(V_ARMED) == 1:
            self.vars[V_FAULT] = 3.0
            self._brake("position_error")

    def _brake(self, cause: str) -> None:
        """#HXBRK: ST outside contour mode; in contour mode the braking ramp after the queue, then the end."""
        self.vars[V_ARMED] = 0.0
        self.vars[V_REQUEST] = 0.0
        self._log_stop(cause)
        if self._var(V_CONTOUR) == 0:
            if not self.buffer and self.seg is None:  # IF (_CM=511): a queue ending at rest is left to finish
                self._c_ST("ABCDEF", log=False)
            return
        dv = max(1, int(self._var(V_DV)))
        if self.cm_axes:
            for inc in braking_increments([self._var(v) for v in BRAKE_VARS], dv):
                self.buffer.append((inc, None))
            self.buffer.append("END")
        self.vars[V_CONTOUR] = 0.0

    def _download(self, text: str) -> str:
        lines = text.split("\r")
        if any(len(ln) > 80 for ln in lines):
            return self._err(60)
        labels = [ln for ln in lines if ln.startswith("#")]
        if len(set(labels)) != len(labels):
            return self._err(61)
        with self._lock:
            if self.threads:
                return self._err(17)
            self.program_text = text
        return ":"
