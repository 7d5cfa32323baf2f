"""``loadcell_gain``: a channel of the load cell reads a constant fraction of the true value."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hexapod_ros.contract import WRENCH_CHANNELS as CHANNELS
from hexapod_ros.core.effects.base import Effect, model_of
from hexapod_ros.core.effects.residuals import axial_spread
from hexapod_ros.core.effects.steady_state import sim_fit
from hexapod_ros.core.twin import TwinModel, untared_rest_reading

__all__ = ["LoadcellGain", "readable_channels"]


def readable_channels(base: TwinModel, data: list, terms: list) -> np.ndarray:
    """(6,) bool: the channels whose simulated signal is not buried in noise (a gain read to about 1 %, 1 /
    sqrt(snr))."""
    m = model_of(base, terms)
    snr = np.zeros(6)
    for d in data:
        s = sim_fit(m, d)
        snr += (s ** 2).sum(axis=0) / d.var_fit
    return snr > 1e4


@dataclass(frozen=True)
class LoadcellGain(Effect):
    name: str = "loadcell_gain"
    labels: tuple = CHANNELS
    null: tuple = (1.0,) * 6
    scale: tuple = (0.01,) * 6
    lower: tuple = (0.2,) * 6
    upper: tuple = (5.0,) * 6
    field_name: str = "loadcell_gain"
    what: str = "a channel of the load cell reads a constant fraction of the true value"

    contract_key = "gain"

    corrects_wrench = True

    def determinable(self, base, data, terms):
        # a channel whose simulated signal is buried in noise: its gain cannot be read; with a load coupling the
        # fx / fy gains belong to it
        mask = readable_channels(base, data, terms).copy()
        if "loadcell_load_coupling" in [t.effect.name for t in terms]:
            mask[[0, 1]] = False
        return mask

    def start(self, base, data, fixed):
        return self.from_model(model_of(base, fixed))

    def evidence(self, term, base, model, data, slopes, best):
        th, sd = term.theta, term.std
        dev = [(c, th[c]) for c in range(6) if term.mask[c]]
        c, g = max(dev, key=lambda cg: abs(cg[1] - 1.0))
        others = [abs(th[k] - 1) for k in range(6) if term.mask[k] and k != c]
        ratio = slopes[c][2]
        unread = [CHANNELS[k] for k in range(6) if not term.mask[k]]
        return (f"{CHANNELS[c]} reads {g:.4f} +- {sd[c]:.4f} of the simulated value (measured/simulated "
                f"{ratio:.4f} at its lines, flat with frequency and with no phase slope)"
                + (f", the other channels within {100 * max(others):.2f} % of 1" if others else "")
                + (f"; {', '.join(unread)} carry too little signal to be read" if unread else "")
                + ("; the axial load did not vary enough to tell a load-dependent sensitivity from this gain"
                   if axial_spread(base, data) < 0.05 * abs(untared_rest_reading(base)[2]) else ""))

    def unread(self, model, W):
        """The reading divided by the channels' gains (a new array)."""
        g = model.loadcell_gain
        return W / g[None, :]
