"""Protection that lives on the DMC-4080: the program the host downloads (DL), starts (XQ #HXPROT,1) and feeds.

What the controller does by itself, whatever happens to the host (Galil DMC-40x0 User Manual ch. 6-7 and the
Firmware Command Reference entries CM/CD/DT, ST, AB, DC, ER, OE, #POSERR, FL/BL, CN, DL, XQ, TIME):

- Contour mode (CM) has no profiler: the controller only interpolates the queued CD increments. DC is the
  deceleration of the independent profiler (ST of a jog, FE/HM homing, PA/PR); the command reference gives no
  DC-profiled stop for contour motion and reports stop code 51 "Contour Stop". We therefore take the conservative
  reading: ST (and AB) in contour mode end the contour at the current interpolated position,
  with no deceleration profile -- the axes are then stopped by the servo loop alone (28.8 m/s^2 in the fake).
  A decelerating stop in contour mode must therefore be made of contour segments: that is what the program does.
- Time base: TIME counts servo samples, and a sample truly lasts TM x 1000/1024 us ("TM1000 actually specifies a
  servo update rate of 976 us", Command Reference TM; TIME "off by 2.4 %", Command Reference TIME): the heartbeat
  timeout in samples, the braking ramp's step per segment and the queue-low threshold are computed with the true
  period (:func:`~.galil_timebase.servo_period_s`), so 1 s of silence is 1024 samples at TM 1000, not 1000.
- Heartbeat and queue: the host writes ``hxhb=TIME`` (the controller's own clock) with every poll. While a contour
  streams (``hxcm=1``), if ``TIME - hxhb`` exceeds ``hxto`` samples, or less than ``QUEUE_LOW_S`` of motion is left in
  the buffer (``_CM > hxlow``: the host is late or dead, and the buffer would run dry and stop the axes abruptly), or
  the host asks (``hxreq=1``), the program appends
  braking segments after what is queued: a linear ramp from the last queued increment (``hxva``..``hxvf``, sent by
  the host with every CD batch) to zero, in steps of at most ``hxdv`` counts per segment (the deceleration limit),
  then the end record (a queue that already ends in its end record, ``hxcm=0``, is left to finish at rest: an ST
  would end it abruptly). The queue is bounded (ContourStreamer ``queue_ahead_s``), so a dead host leaves at most
  queue_ahead_s of motion plus the braking distance v^2/2a. Outside contour mode the program sends ST, which
  decelerates at DC. The fault is latched in ``hxflt`` (1 heartbeat lost, 2 stop requested, 3 position error, 4 the
  queue ran low) and
  the program disarms (``hxarm=0``) until the host re-arms it.
- Error limit: ER at ``error_limit_m`` with OE 0 and an #POSERR handler that brakes the same way (fault 3). OE 1
  would switch the amplifiers off: the platform would then coast with a submerged model on it, which is not a
  stop. #POSERR keeps the servo on and decelerates within the limit.
- Software limits FL/BL at the stroke ends in counts (set once the axes are homed: before DP the counts mean
  nothing); limit-switch polarity CN read at install and refused when it is not what the switches need.
- Limit switches: SD, "the linear deceleration rate of the motors when a limit switch has been reached" (Command
  Reference, SD; without it the controller uses DC), set to the same deceleration. The reference names no mode in
  which SD does not apply, so the fake decelerates at SD at a switch in contour mode too, and at DC at FL/BL.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hexapod_ros.hardware.galil_timebase import servo_period_s

V_HEARTBEAT = "hxhb"  # TIME of the host's last heartbeat
V_TIMEOUT = "hxto"  # heartbeat timeout, samples of TIME
V_ARMED = "hxarm"  # 1 while the program watches
V_FAULT = "hxflt"  # latched cause of the last stop (FAULT_TEXT)
V_REQUEST = "hxreq"  # host's stop request
V_CONTOUR = "hxcm"  # 1 while a contour streams (set by the host)
V_DV = "hxdv"  # largest velocity change per segment, counts/segment
V_LOW = "hxlow"  # _CM above this while streaming: the queue is about to run dry (the host is late or dead)
V_HOMED = "hxhome"  # set by home() after DP: survives a host reconnect, cleared by a controller reset
BRAKE_VARS = ("hxva", "hxvb", "hxvc", "hxvd", "hxve", "hxvf")  # last queued increment per axis, counts/segment
FAULT_TEXT = {1: "heartbeat lost", 2: "stop requested", 3: "position error above ER",
              4: "host late: the contour queue ran low"}
LABEL = "HXPROT"
CONTOUR_SLOTS = 511  # _CM of an empty contour buffer (DMC-40x0)
HEARTBEAT_TIMEOUT_S = 1.0  # default host silence that brakes (the queue-low check catches a dying host first)
QUEUE_LOW_S = 0.02  # motion left in the queue, without its end record, that makes the program brake
AXES = "ABCDEF"


@dataclass(frozen=True)
class Protection:
    """What :meth:`GalilClient.install_protection` sets on the controller (SI units)."""

    heartbeat_timeout_s: float  # host silence that stops the axes (while streaming)
    decel: float  # m/s^2: every stop's deceleration (a fraction of the actuator limit)
    decel_limit: float  # m/s^2: the actuator limit (config actuator max_acceleration)
    error_limit_m: float  # ER: following error that brakes (#POSERR)
    min_length: float  # m: BL at this length
    max_length: float  # m: FL at this length
    segment_s: float = 0.002  # contour segment the braking ramp is made of, in TM's units (2**DT x TM us)
    limit_polarity: int = -1  # CN: -1 active-low switches (the rig's), 1 active-high
    thread: int = 1
    label: str = LABEL

    @classmethod
    def of(cls, hexapod, heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S, decel_fraction: float = 0.8,
           error_limit_m: float = 0.005, segment_s: float = 0.002, limit_polarity: int = -1) -> "Protection":
        act = hexapod.actuator
        for name, v, lo, hi in (("heartbeat_timeout_s", heartbeat_timeout_s, 0.004, 10.0),
                                ("decel_fraction", decel_fraction, 0.05, 1.0),
                                ("error_limit_m", error_limit_m, 1e-5, 0.1), ("segment_s", segment_s, 5e-4, 0.26)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"Protection {name} = {v!r} outside [{lo:g}, {hi:g}]")
        if limit_polarity not in (-1, 1):
            raise ValueError(f"Protection limit_polarity = {limit_polarity!r}: -1 (active-low) or 1 (active-high)")
        return cls(float(heartbeat_timeout_s), decel_fraction * act.max_acceleration, act.max_acceleration,
                   float(error_limit_m), act.min_length, act.max_length, float(segment_s), int(limit_polarity))

    def braking_distance(self, speed: float) -> float:
        """m travelled while braking from ``speed`` (m/s) at :attr:`decel`."""
        return speed * speed / (2.0 * self.decel)

    def true_segment_s(self, sample_time_us: float) -> float:
        """The braking segment's true length at TM ``sample_time_us``: its 2**DT samples x the true servo period."""
        return max(1, round(self.segment_s * 1e6 / sample_time_us)) * servo_period_s(sample_time_us)

    def setup_commands(self, scale, sample_time_us: float, homed: bool = True) -> list:
        """ER, OE, DC, SD, FL/BL (only when homed) and the program's parameters, as commands; every time in true
        servo samples of TM ``sample_time_us`` (the module docstring)."""
        cpm = scale.counts_per_metre
        er = int(round(self.error_limit_m * cpm))
        dc = int(round(self.decel * cpm))  # counts/s^2: DC and SD are per second (the controller scales by TM)
        seg = self.true_segment_s(sample_time_us)
        dv = max(1, int(math.floor(self.decel * cpm * seg ** 2)))
        to = max(2, int(math.ceil(self.heartbeat_timeout_s / servo_period_s(sample_time_us) - 1e-9)))
        six = lambda v: ",".join(str(int(x)) for x in np.broadcast_to(v, (6,)))  # noqa: E731
        cmds = [f"ER {six(er)}", f"OE {six(0)}", f"DC {six(dc)}", f"SD {six(dc)}"]
        if homed:
            cmds += [f"FL {six(np.floor(scale.to_counts(np.full(6, self.max_length))))}",
                     f"BL {six(np.ceil(scale.to_counts(np.full(6, self.min_length))))}"]
        low = CONTOUR_SLOTS - max(2, int(math.ceil(QUEUE_LOW_S / seg - 1e-9)))
        return cmds + [f"{V_TIMEOUT}={to}", f"{V_DV}={dv}", f"{V_LOW}={low}", f"{V_ARMED}=0", f"{V_FAULT}=0",
                       f"{V_REQUEST}=0",
                       f"{V_CONTOUR}=0"] + [f"{v}=0" for v in BRAKE_VARS]

    def program(self) -> str:
        """The DMC program text (lines of at most 80 characters)."""
        a, b, c, d, e, f = BRAKE_VARS
        ints = ["hxia", "hxib", "hxic", "hxid", "hxie", "hxig"]
        lines = [
            f"#{self.label}",
            f"{V_ARMED}=1",
            "#HXLOOP",
            "WT 2",
            f"IF ({V_ARMED}=1)",
            f"IF (({V_CONTOUR}=1)&((TIME-{V_HEARTBEAT})>{V_TIMEOUT}))",
            f"{V_FAULT}=1",
            "JS #HXBRK",
            "ENDIF",
            f"IF (({V_CONTOUR}=1)&(_CM>{V_LOW}))",
            f"{V_FAULT}=4",
            "JS #HXBRK",
            "ENDIF",
            f"IF ({V_REQUEST}=1)",
            f"{V_FAULT}=2",
            "JS #HXBRK",
            "ENDIF",
            "ENDIF",
            "JP #HXLOOP",
            "EN",
            "#HXBRK",
            f"{V_ARMED}=0;{V_REQUEST}=0",
            f"IF ({V_CONTOUR}=0)",
            "IF (_CM=511)",
            f"ST {AXES}",
            "ENDIF",
            "EN",
            "ENDIF",
            f"hxm=@ABS[{a}]",
        ]
        for v in (b, c, d, e, f):
            lines += [f"IF (@ABS[{v}]>hxm)", f"hxm=@ABS[{v}]", "ENDIF"]
        lines += [f"hxnb=@INT[hxm/{V_DV}]+1", "hxk=hxnb", "#HXB1", "hxk=hxk-1", "hxr=hxk/hxnb"]
        lines += [f"{i}=@RND[{v}*hxr]" for i, v in zip(ints, BRAKE_VARS)]
        lines += ["CD " + ",".join(ints), "JP #HXB1,hxk>0", "CD 0,0,0,0,0,0=0", f"{V_CONTOUR}=0", "EN",
                  "#POSERR", f"IF ({V_ARMED}=1)", f"{V_FAULT}=3", "JS #HXBRK", "ENDIF", "RE 1"]
        return "\r".join(lines)


def braking_increments(last_increment, dv: int) -> list:
    """The program's ramp: the increments (counts per segment) it appends from ``last_increment`` (6,)."""
    v = [float(x) for x in last_increment]
    m = max(abs(x) for x in v)
    n = int(m // dv) + 1
    out = []
    for k in range(n - 1, -1, -1):
        r = k / n
        out.append([int(math.floor(x * r + 0.5)) if x * r >= 0 else -int(math.floor(-x * r + 0.5)) for x in v])
    return out
