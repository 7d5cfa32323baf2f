"""The DMC-40x0's time base: ``TM n`` sets a servo period of n * 1000/1024 us.

"TM1000 actually specifies a servo update rate of 976 us" (DMC-40x0 User Manual); the TIME operand, which counts
servo samples, is off by 2.4 % for the same reason (Command Reference, TIME).
"""
from __future__ import annotations

import math

__all__ = ["TM_TICK_S", "servo_period_s", "dt_exponent"]

#: seconds of true servo period per microsecond of TM
TM_TICK_S = 1e-6 * 1000.0 / 1024.0


def servo_period_s(tm_us: float) -> float:
    """The true servo period of a DMC-40x0 whose TM is ``tm_us`` (976.5625 us for the default TM 1000)."""
    return float(tm_us) * TM_TICK_S


def dt_exponent(dt_ms: float, sample_time_us: float) -> int:
    """n such that 2**n servo samples of TM ``sample_time_us`` == dt_ms in TM's units (n = 1..8), else ValueError.
    The segment then truly lasts 2**n x the true servo period (:func:`servo_period_s`)."""
    ratio = dt_ms * 1000.0 / sample_time_us
    n = int(round(math.log2(ratio))) if ratio > 0 else 0
    if not 1 <= n <= 8 or abs(2 ** n - ratio) > 1e-6 * ratio:
        raise ValueError(f"contour segment {dt_ms:g} ms is not 2**n (n = 1..8) samples of {sample_time_us:g} us")
    return n
