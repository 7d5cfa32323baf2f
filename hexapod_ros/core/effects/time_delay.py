"""``time_delay``: the platform moves a fixed time after it is commanded (the paper's 41.1 ms trigger-to-motion
delay; its phase falls linearly with frequency, the magnitude stays)."""
from __future__ import annotations

from dataclasses import dataclass

from hexapod_ros.contract import WRENCH_CHANNELS as CHANNELS
from hexapod_ros.core.effects.base import ScalarEffect, grid_start

__all__ = ["TimeDelay"]


@dataclass(frozen=True)
class TimeDelay(ScalarEffect):
    name: str = "time_delay"
    labels: tuple = ("delay_s",)
    null: tuple = (0.0,)
    scale: tuple = (0.01,)
    lower: tuple = (0.0,)
    upper: tuple = (1.0,)
    field_name: str = "delay_s"
    what: str = "the platform moves a fixed time after it is commanded"

    def start(self, base, data, fixed):
        return grid_start(self, base, data, fixed)

    def evidence(self, term, base, model, data, slopes, best):
        th, sd = term.theta, term.std
        return (f"the phase of measured to simulated falls linearly with frequency at {slopes[best][0]:.2f} deg/Hz on "
                f"{CHANNELS[best]} (a delay of {slopes[best][1] * 1e3:.1f} ms) while the magnitude ratio stays "
                f"{slopes[best][2]:.3f}; fitted delay {th[0] * 1e3:.2f} +- {sd[0] * 1e3:.2f} ms")

    def identify_options(self, params):
        # of the motion behind its command: identify() removes it on the commanded input
        return {"motion_delay_s": float(params["delay_s"])}
