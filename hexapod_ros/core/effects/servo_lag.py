"""``servo_lag``: the platform follows its command through a first-order lag ``1 / (1 + i w T)`` (the phase bends
as a delay's does, but the magnitude falls too)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hexapod_ros.core.effects.base import Effect, grid_start
from hexapod_ros.core.twin import TwinModel

__all__ = ["ServoLag"]


@dataclass(frozen=True)
class ServoLag(Effect):
    name: str = "servo_lag"
    labels: tuple = ("time_constant_s",)
    null: tuple = (0.0,)
    scale: tuple = (0.01,)
    lower: tuple = (0.0,)
    upper: tuple = (1.0,)
    field_name: str = "servo_time_constant_s"
    what: str = "the platform follows its command through a first-order lag"

    def apply(self, model: TwinModel, theta) -> TwinModel:
        th = np.asarray(theta, dtype=float)
        return model.with_effects(servo_time_constant_s=max(0.0, float(th[0])))

    def from_model(self, model: TwinModel) -> np.ndarray:
        return np.array([model.servo_time_constant_s])

    def contract_form(self, th, sd):
        return {"time_constant_s": th[0]}, {"time_constant_s": sd[0]}

    def raw_parameters(self, params):
        return [params["time_constant_s"]]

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
