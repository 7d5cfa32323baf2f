"""``servo_lag``: the platform follows its command through a first-order lag ``1 / (1 + i w T)`` (the phase bends
as a delay's does, but the magnitude falls too)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hexapod_ros.core.effects.base import ScalarEffect, grid_start

__all__ = ["ServoLag"]


@dataclass(frozen=True)
class ServoLag(ScalarEffect):
    name: str = "servo_lag"
    labels: tuple = ("time_constant_s",)
    null: tuple = (0.0,)
    scale: tuple = (0.01,)
    lower: tuple = (0.0,)
    upper: tuple = (1.0,)
    field_name: str = "servo_time_constant_s"
    what: str = "the platform follows its command through a first-order lag"

    def start(self, base, data, fixed):
        return grid_start(self, base, data, fixed)

    def evidence(self, term, base, model, data, slopes, best):
        T, sd = term.theta[0], term.std
        fmax = max(float(d.command.omega.max()) for d in data) / (2 * np.pi)
        return (f"the phase lags as -atan(w T) and the magnitude ratio falls to {1 / math.hypot(1, 2 * math.pi * fmax * T):.3f} "
                f"at {fmax:.2f} Hz, as a first-order lag of T = {T * 1e3:.2f} +- {sd[0] * 1e3:.2f} ms does (a pure delay "
                "keeps the magnitude)")

    def identify_options(self, params):
        # identify() divides the acceleration at each line by 1 + i w T
        return {"servo_time_constant_s": float(params["time_constant_s"])}
