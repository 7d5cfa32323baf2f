"""``datum_offset``: the payload's true centre of gravity is offset from the configured one (platform axes); the
moments then carry m a x r."""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from hexapod_ros.core.effects.base import Effect

__all__ = ["DatumOffset"]


@dataclass(frozen=True)
class DatumOffset(Effect):
    name: str = "datum_offset"
    labels: tuple = ("x", "y", "z")
    null: tuple = (0.0,) * 3
    scale: tuple = (0.01,) * 3
    lower: tuple = (-1.0,) * 3
    upper: tuple = (1.0,) * 3
    field_name: str = "datum_offset_m"
    what: str = "the payload's true centre of gravity is offset from the configured one (platform axes)"

    def contract_form(self, th, sd):
        return {"offset_m": [v if v is not None else 0.0 for v in th]}, {"offset_m": sd}

    def raw_parameters(self, params):
        return list(params["offset_m"])

    def evidence(self, term, base, model, data, slopes, best):
        th, sd = term.theta, term.std
        return (f"the moments carry m a x r of a centre of gravity {np.round(th * 1e3, 1).tolist()} mm from the "
                f"configured one (+- {np.round(np.nan_to_num(sd) * 1e3, 2).tolist()} mm): the torque residual "
                "correlates with the acceleration")

    def correct_setup(self, setup, params):
        """The set-up with the payload's centre of gravity moved by the offset (for the weight removal and the
        solid mass)."""
        off = np.asarray(params["offset_m"], dtype=float)
        pl = setup.payload
        return replace(setup, payload=replace(pl, cg_in_platform=tuple(np.asarray(pl.cg_in_platform) + off)))
